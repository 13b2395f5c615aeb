"""A long fuzzing campaign over every reader a user's file reaches.

Runs the strategies and checks of `tests/io/readers_fuzz_test.py` (its
`READERS`: clouds, LZF, depth images, masks, camera files, sidecars,
captures, model files) with many more examples than the test suite, in
chunks of fresh seeds, until `--examples` cases or `--seconds` per reader.
A failure is any outcome the checks do not allow (a traceback other than
the one-line `InputError`, a MemoryError, an allocation over the checks'
cap, a case running past `--case_timeout`); failures are counted, not
shrunk, and the first example of each kind is kept.

  python benchmarks/fuzz_readers.py --examples 20000 --seconds 15
  python benchmarks/fuzz_readers.py --readers ply,pcd --examples 5000

Prints a table and writes JSON (`-o`): per reader the cases tried, the
seconds taken and the failures found.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import signal
import sys
import time
import traceback
import warnings

os.environ.setdefault("JAX_PLATFORMS", "cpu")

_TEST = (pathlib.Path(__file__).parents[1] / "tests" / "io"
         / "readers_fuzz_test.py")
_CHUNK = 500


def _test_module():
  spec = importlib.util.spec_from_file_location("readers_fuzz_test", _TEST)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


class _Hang(Exception):
  pass


def _on_alarm(signum, frame):
  raise _Hang("the case ran past --case_timeout")


def _signature(err: BaseException) -> str:
  """`Type at file:line`, of the deepest frame in jaxsc (else the last)."""
  frames = traceback.extract_tb(err.__traceback__)
  ours = [f for f in frames if "/jaxsc/" in f.filename] or frames[-1:]
  where = (f"{pathlib.Path(ours[-1].filename).name}:{ours[-1].lineno}"
           if ours else "?")
  return f"{type(err).__name__} at {where}"


def campaign(strategy, check, *, examples, seconds, seed, case_timeout,
             profile):
  """Fuzzes one reader; returns its JSON record."""
  from hypothesis import given, settings
  from hypothesis import seed as seeded

  failures, count, start = {}, [0], time.monotonic()

  def run(case):
    if time.monotonic() - start > seconds:
      return  # out of time: the chunk's remaining cases are only drawn
    count[0] += 1
    signal.alarm(case_timeout)
    try:
      check(case)
    except Exception as err:  # noqa: BLE001 - every failure is recorded
      kind = failures.setdefault(_signature(err), {
        "count": 0, "message": str(err).strip()[:500],
        "example": repr(case)[:2000]})
      kind["count"] += 1
    finally:
      signal.alarm(0)

  chunk = 0
  while count[0] < examples and time.monotonic() - start < seconds:
    size = min(_CHUNK, examples - count[0])
    test = given(strategy())(run)
    test = settings(profile, max_examples=size, derandomize=False)(test)
    seeded(seed * 100003 + chunk)(test)()
    chunk += 1
  elapsed = time.monotonic() - start
  return {"cases": count[0], "seconds": round(elapsed, 1),
          "cases_per_s": round(count[0] / elapsed, 1),
          "failures": sum(f["count"] for f in failures.values()),
          "kinds": failures}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
    description=__doc__.split("\n\n")[0],
    formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--examples", type=int, default=20000,
                      help="cases per reader at most")
  parser.add_argument("--seconds", type=float, default=float("inf"),
                      help="time per reader at most")
  parser.add_argument("--readers", default="",
                      help="comma-separated READERS names (default all)")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--case_timeout", type=int, default=20,
                      help="seconds one case may take before it counts as "
                      "a hang")
  parser.add_argument("-o", "--output", default=str(
    pathlib.Path(__file__).parent / "results" / "fuzz_readers.json"))
  args = parser.parse_args(argv)
  warnings.simplefilter("ignore")
  module = _test_module()
  names = args.readers.split(",") if args.readers else list(module.READERS)
  signal.signal(signal.SIGALRM, _on_alarm)
  records, start = {}, time.monotonic()
  print(f"{'reader':<12} {'cases':>7} {'s':>7} {'failures':>8}")
  for name in names:
    strategy, check = module.READERS[name]
    records[name] = campaign(
      strategy, check, examples=args.examples, seconds=args.seconds,
      seed=args.seed, case_timeout=args.case_timeout,
      profile=module.PROFILE)
    r = records[name]
    print(f"{name:<12} {r['cases']:>7} {r['seconds']:>7} "
          f"{r['failures']:>8}", flush=True)
    for kind, info in r["kinds"].items():
      print(f"  {kind} x{info['count']}: {info['message'][:200]}\n"
            f"    example: {info['example'][:300]}")
  total = {"cases": sum(r["cases"] for r in records.values()),
           "failures": sum(r["failures"] for r in records.values()),
           "seconds": round(time.monotonic() - start, 1)}
  print(f"{'total':<12} {total['cases']:>7} {total['seconds']:>7} "
        f"{total['failures']:>8}")
  given = sys.argv[1:] if argv is None else list(argv)
  out = {"command": " ".join(["python", "benchmarks/fuzz_readers.py",
                              *given]),
         "seed": args.seed, "examples": args.examples,
         "seconds_per_reader": args.seconds, "cpus": os.cpu_count(),
         "total": total, "readers": records}
  path = pathlib.Path(args.output)
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(out, indent=1) + "\n")
  print(f"wrote {path}")
  return 1 if total["failures"] else 0


if __name__ == "__main__":
  sys.exit(main())
