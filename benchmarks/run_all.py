"""Runs every benchmarks/bm_*.py and writes one JSON list of records.

  python benchmarks/run_all.py [--only NAME ...] --json FILE

NAME is a module name without the `bm_` prefix (e.g. `render`).
"""

from __future__ import annotations

import argparse
import importlib
import pathlib
import sys
import traceback

_HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE))

import common  # noqa: E402


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--only", nargs="*", default=None,
                      help="benchmark names without the bm_ prefix")
  parser.add_argument("--json", default=None, help="output JSON file")
  args = parser.parse_args()
  names = sorted(p.stem[3:] for p in _HERE.glob("bm_*.py"))
  if args.only:
    unknown = sorted(set(args.only) - set(names))
    if unknown:
      parser.error(f"unknown benchmark(s) {unknown}; known: {names}")
    names = [n for n in names if n in args.only]
  records, failed = [], []
  for name in names:
    print(f"== bm_{name}", flush=True)
    try:
      module = importlib.import_module(f"bm_{name}")
      new = module.run()
    except Exception:  # noqa: BLE001 - report and go on with the others
      traceback.print_exc()
      failed.append(name)
      continue
    common.print_table(new)
    records.extend(new)
  print("== all")
  if records:
    common.print_table(records)
  if args.json:
    common.write_json(records, args.json)
  if failed:
    print(f"failed: {failed}", file=sys.stderr)
  return 1 if failed else 0


if __name__ == "__main__":
  sys.exit(main())
