"""What the commands share: flag parsing, and the flags of a dataset split.

Each of these commands keeps its flags in its own `flags.FlagValues`, not in
absl's global `FLAGS`, so both (and other commands defining `--output` or
`--seed`) can be imported into one process, as the tests do. The parser
takes the command's flags first, then absl's own (`--verbosity`, ...) from
the rest; any flag error exits with status 2.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence

from absl import app, flags, logging

HELP_FLAGS = ("-h", "--help", "-help", "--helpshort", "--helpfull")


def is_number(text: str) -> bool:
  """Whether `text` parses as a float (so it is no flag and no path)."""
  try:
    float(text)
  except ValueError:
    return False
  return True


def join_vector_flags(argv: list[str], names: Sequence[str]) -> list[str]:
  """Joins the numbers after a vector flag into one comma-separated value.

  `--intrinsics 1 2 3 4` becomes `--intrinsics=1,2,3,4`, which absl can
  parse as one string flag.

  Args:
    argv: the command line, program name first.
    names: the flags that take several numbers.

  Returns:
    The rewritten command line.
  """
  out, i = [], 0
  while i < len(argv):
    token = argv[i]
    name = token[2:] if token.startswith("--") else None
    if name in names and i + 1 < len(argv) and is_number(argv[i + 1]):
      j = i + 1
      while j < len(argv) and is_number(argv[j]):
        j += 1
      out.append(f"--{name}=" + ",".join(argv[i + 1:j]))
      i = j
      continue
    out.append(token)
    i += 1
  return out


def flags_parser(flag_values: flags.FlagValues, program: str, doc: str,
                 vector_flags: Sequence[str] = ()
                 ) -> Callable[[list[str]], list[str]]:
  """An `app.run` flags parser for a command's own `FlagValues`.

  Args:
    flag_values: the command's flags.
    program: e.g. "jaxsc complete", for messages.
    doc: the command's help text (its module docstring).
    vector_flags: flags that take several space-separated numbers.

  Returns:
    `argv -> positional arguments` (program name first).
  """
  def parse(argv: list[str]) -> list[str]:
    if any(arg in HELP_FLAGS for arg in argv[1:]):
      print(doc.strip() + "\n\nflags:\n" + flag_values.get_help())
      sys.exit(0)
    try:
      rest = flag_values(join_vector_flags(list(argv), vector_flags),
                         known_only=True)
      return flags.FLAGS(rest)
    except flags.Error as err:
      print(f"{program}: {err}\nTry --help.", file=sys.stderr)
      sys.exit(2)

  return parse


def run(main: Callable[[list[str]], int], argv: list[str],
        flag_values: flags.FlagValues, doc: str,
        vector_flags: Sequence[str] = ()) -> None:
  """Runs a command's absl main with its own flags, from their defaults.

  A `app.UsageError` from `main` prints one line and exits with status 2.

  Args:
    main: the absl main, returning the exit status.
    argv: the command line, program name first.
    flag_values: the command's flags.
    doc: its help text.
    vector_flags: see `flags_parser`.
  """
  program = argv[0]

  def checked(args: list[str]) -> int:
    try:
      return main(args)
    except app.UsageError as err:
      print(f"{program}: {err}\nTry --help.", file=sys.stderr)
      return 2

  flag_values.unparse_flags()
  app.run(checked, argv=argv,
          flags_parser=flags_parser(flag_values, program, doc, vector_flags))


def quiet_libraries() -> None:
  """Hides INFO logs of JAX's start-up unless --verbosity was given."""
  if not flags.FLAGS["verbosity"].present:
    logging.set_verbosity(logging.WARNING)


def definer(flag_values: flags.FlagValues) -> Callable[..., flags.FlagHolder]:
  """`define(kind, name, default, help, **kwargs)` into `flag_values`.

  `kind` names absl's `DEFINE_<kind>` ("string", "integer", "enum", ...).
  """

  def define(kind, name, default, text, **kwargs):
    return getattr(flags, f"DEFINE_{kind}")(name, default, help=text,
                                            flag_values=flag_values, **kwargs)

  return define


@dataclasses.dataclass(frozen=True)
class SplitFlags:
  """The flags of a command that runs models over a dataset split."""

  dataset: flags.FlagHolder
  protocol: flags.FlagHolder
  split: flags.FlagHolder
  output: flags.FlagHolder
  max_views: flags.FlagHolder
  batch_size: flags.FlagHolder
  augment: flags.FlagHolder
  seed: flags.FlagHolder
  quiet: flags.FlagHolder


def define_split_flags(flag_values: flags.FlagValues, *, split: str,
                       quiet: str) -> SplitFlags:
  """Defines `--dataset --protocol --split --output --max_views
  --batch_size --augment --seed --quiet` (`jaxsc evaluate`, `jaxsc sweep`).

  Args:
    flag_values: the command's own flags.
    split: the default split ("test" to evaluate, "val" to tune).
    quiet: what `--quiet` still prints.
  """
  define = definer(flag_values)
  return SplitFlags(
    dataset=define("string", "dataset", None, "dataset directory"),
    protocol=define("enum", "protocol", "view",
                    "novel views of training objects, or novel instances",
                    enum_values=["view", "instance", "novel_view",
                                 "novel_instance"]),
    split=define("enum", "split", split, "dataset split",
                 enum_values=["train", "val", "test"]),
    output=define("string", "output", None, "output folder",
                  short_name="o"),
    max_views=define("integer", "max_views", None,
                     "use at most N views, evenly spread over the split; "
                     "default all"),
    batch_size=define("integer", "batch_size", 4, "views per compiled call"),
    augment=define("bool", "augment", True,
                   "Algorithm 1's noise on the inputs, as the official "
                   "evaluation"),
    seed=define("integer", "seed", 0, "seed of the inputs and sampling"),
    quiet=define("bool", "quiet", False, f"print {quiet} only"))


def check_split_flags(split_flags: SplitFlags,
                      more: Sequence[tuple[flags.FlagHolder, int]] = ()
                      ) -> None:
  """Usage errors (exit 2) for a missing dataset or output, or a count
  below its least value (`max_views`, `batch_size` and `more`)."""
  for flag in (split_flags.dataset, split_flags.output):
    if flag.value is None:
      raise app.UsageError(f"give --{flag.name}", exitcode=2)
  for flag, low in ((split_flags.max_views, 1), (split_flags.batch_size, 1),
                    *more):
    if flag.value is not None and flag.value < low:
      raise app.UsageError(f"--{flag.name} must be >= {low}, got "
                           f"{flag.value}", exitcode=2)


def split_views(split_flags: SplitFlags, log: Callable[[str], None]
                ) -> tuple[str, int, int] | None:
  """`(protocol, views in the split, views to use)`, or None after logging
  why the dataset cannot serve them."""
  from jaxsc.data.dataset import Dataset, DatasetError
  from jaxsc.evaluation import views

  protocol = views.protocol_name(split_flags.protocol.value)
  try:
    total = len(Dataset(split_flags.dataset.value).split(
      protocol, split_flags.split.value))
  except DatasetError as err:
    log(f"error: --dataset: {err}")
    return None
  views = len(views.select_views(total, split_flags.max_views.value))
  if not views:
    log(f"error: --dataset {split_flags.dataset.value}: the {protocol} "
        f"{split_flags.split.value} split holds no view")
    return None
  return protocol, total, views
