"""What the `complete` and `demo` commands share: their flag parsing.

Each of these commands keeps its flags in its own `flags.FlagValues`, not in
absl's global `FLAGS`, so both (and other commands defining `--output` or
`--seed`) can be imported into one process, as the tests do. The parser
takes the command's flags first, then absl's own (`--verbosity`, ...) from
the rest; any flag error exits with status 2.
"""

from __future__ import annotations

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
