"""The one builder of `jaxsc` commands, and the flags commands share.

Every command module makes one `Command` from its name and docstring,
defines its flags through it and hands `Command.run` its `main`:

  COMMAND = command.Command("views", __doc__)
  _OUTPUT = COMMAND.output("views.png", "PNG file to write")
  _SEED = COMMAND.seed("first mug seed")

  def run(argv):
    COMMAND.run(main, argv)

So every command behaves the same: `--help` prints the module docstring
and the flags (exit 0); a usage error (unknown flag, bad value, missing
required flag, or an `app.UsageError` from `main`) prints one line `jaxsc
CMD: problem. Try --help.` on stderr and exits 2; `--quiet` is on every
command, `-o/--output` on every one that writes, `--seed` defaults to 0 and
`--batch_size` to 4 wherever they exist. Flags live in the command's own
`flags.FlagValues`, not absl's global `FLAGS`, so every command can be
imported into one process, as the tests do; absl's own flags
(`--verbosity`, ...) are parsed from what the command leaves.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import textwrap
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import NoReturn

from absl import app, flags, logging

HELP_FLAGS = ("-h", "--help", "-help", "--helpshort", "--helpfull")
# The exit status of a command stopped by SIGINT (128 + 2, as shells).
INTERRUPTED = 130
# Defaults of the flags several commands define: one value everywhere, so
# a flag means the same in each command.
SEED = 0
# complete pads a short batch to this size, so a smaller default wastes
# less on one input; 4 was also the fastest per shape in README's Speed.
BATCH_SIZE = 4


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


def quiet_libraries() -> None:
  """Hides INFO logs (JAX's start-up, orbax's saves) unless --verbosity was
  given."""
  if not flags.FLAGS["verbosity"].present:
    logging.set_verbosity(logging.WARNING)


def _default_text(flag: flags.Flag) -> str:
  value = flag.default
  if value is None or value == []:
    return ""
  if isinstance(value, bool):
    value = str(value).lower()
  elif isinstance(value, list | tuple):
    value = ",".join(map(str, value))
  return f" (default: {value})"


class Command:
  """One `jaxsc` command: its flags, help, parsing and usage errors.

  Attributes:
    name: e.g. "train".
    program: e.g. "jaxsc train", the start of every message.
    flags: the command's own `flags.FlagValues`.
    quiet: the `--quiet` flag.
    overrides: after parsing, `{"a.b": "text"}` of the
      `--<overrides>.a.b=text` arguments, in order (see `__init__`).
  """

  def __init__(self, name: str, doc: str, *, quiet: str = "errors",
               args: bool = False, vector_flags: Sequence[str] = (),
               overrides: str | None = None):
    """Makes a command with its `--quiet` flag.

    Args:
      name: the command's name.
      doc: its help text (the module docstring, with examples).
      quiet: what `--quiet` still prints.
      args: whether it takes positional arguments (else they are a usage
        error).
      vector_flags: flags that take several space-separated numbers.
      overrides: a prefix, e.g. "config": `--config.a.b=value` (or
        `--config.a.b value`) arguments are collected into `overrides`
        instead of being parsed as flags.
    """
    self.name, self.program, self.doc = name, f"jaxsc {name}", doc
    self.flags = flags.FlagValues()
    self.overrides: dict[str, str] = {}
    self._args, self._vector_flags = args, tuple(vector_flags)
    self._prefix = overrides
    self._listed: list[flags.FlagHolder] = []
    self._aliases: dict[str, list[str]] = {}
    self._required: list[flags.FlagHolder] = []  # FlagHolder has no ==
    self.quiet = self.define("bool", "quiet", False, f"print {quiet} only")

  def define(self, kind: str, name: str, default, text: str, *,
             required: bool = False, **kwargs) -> flags.FlagHolder:
    """Defines `--name` with absl's `DEFINE_<kind>` ("string", "integer",
    "enum", "multi_string", ...); `kwargs` go to it (`short_name`,
    `enum_values`, `lower_bound`, ...). A `required` flag left unset is a
    usage error."""
    holder = getattr(flags, f"DEFINE_{kind}")(
      name, default, help=text, flag_values=self.flags, **kwargs)
    self._listed.append(holder)
    if required:
      self._required.append(holder)
    return holder

  def alias(self, name: str, original: str) -> None:
    """`--name` also sets `--original`."""
    flags.DEFINE_alias(name, original, flag_values=self.flags)
    self._aliases.setdefault(original, []).append(name)

  def output(self, default: str | None = None, text: str = "output folder",
             *, required: bool = False) -> flags.FlagHolder:
    """`-o/--output`, where the command writes."""
    return self.define("string", "output", default, text, short_name="o",
                       required=required)

  def seed(self, text: str) -> flags.FlagHolder:
    """`--seed`, default `SEED`."""
    return self.define("integer", "seed", SEED, text)

  def batch_size(self, text: str = "views per compiled call"
                 ) -> flags.FlagHolder:
    """`--batch_size`, default `BATCH_SIZE`."""
    return self.define("integer", "batch_size", BATCH_SIZE, text,
                       lower_bound=1)

  def help(self) -> str:
    """The docstring, then each flag with its names, help and default."""
    lines = [self.doc.strip(), "", "flags:"]
    # --quiet last: the command's own flags matter more.
    for holder in sorted(self._listed, key=lambda h: h.name == "quiet"):
      flag = self.flags[holder.name]
      names = [f"-{flag.short_name}"] if flag.short_name else []
      names.append(f"--[no]{flag.name}" if flag.boolean
                   else f"--{flag.name}")
      names += [f"--{a}" for a in self._aliases.get(flag.name, [])]
      required = (" (required)" if any(holder is h for h in self._required)
                  else "")
      lines.append("  " + ", ".join(names))
      text = " ".join((flag.help + required).split())
      lines += textwrap.wrap(text + _default_text(flag), 78,
                             initial_indent=" " * 6, subsequent_indent=" " * 6)
    lines += ["", "absl's logging flags (--verbosity=0 shows INFO logs, "
              "...) apply too."]
    return "\n".join(lines)

  def usage_error(self, error: Exception | str) -> int:
    """Prints `jaxsc CMD: problem. Try --help.` on one line of stderr;
    returns the exit status 2."""
    problem = " ".join(str(error).split()).rstrip(".")
    print(f"{self.program}: {problem}. Try --help.", file=sys.stderr)
    return 2

  def _take_overrides(self, argv: list[str]) -> list[str]:
    """`argv` without the `--<prefix>.key[=]value` arguments, which go to
    `self.overrides`."""
    self.overrides = {}
    if self._prefix is None:
      return argv
    start = f"--{self._prefix}."
    out, i = [], 0
    while i < len(argv):
      token = argv[i]
      i += 1
      if not token.startswith(start):
        out.append(token)
        continue
      key, equals, value = token[len(start):].partition("=")
      if not equals:
        if i == len(argv) or (argv[i].startswith("-")
                              and not is_number(argv[i])):
          raise app.UsageError(f"{token} needs a value: {token}=VALUE")
        value, i = argv[i], i + 1
      if not key:
        raise app.UsageError(f"{token}: name a key, e.g. "
                             f"{start}train.num_steps=10")
      self.overrides[key] = value
    return out

  def parse(self, argv: list[str]) -> list[str]:
    """An `app.run` flags parser: the positional arguments, program first.

    Exits 0 after printing the help, 2 after a usage error.
    """
    if any(arg in HELP_FLAGS for arg in argv[1:]):
      print(self.help())
      sys.exit(0)
    try:
      argv = join_vector_flags(self._take_overrides(list(argv)),
                               self._vector_flags)
      rest = flags.FLAGS(self.flags(argv, known_only=True))
      if not self._args and len(rest) > 1:
        raise app.UsageError(f"unexpected arguments {rest[1:]}")
      for holder in self._required:
        if holder.value is None:
          raise app.UsageError(f"give --{holder.name}")
    except (flags.Error, app.UsageError) as err:
      sys.exit(self.usage_error(err))
    return rest

  def run(self, main: Callable[[list[str]], int | None],
          argv: list[str]) -> NoReturn:
    """Parses `argv` (program name first) from the flags' defaults and
    exits with `main`'s status; an `app.UsageError` from `main` is a usage
    error (exit 2), Ctrl-C (SIGINT) one line `jaxsc CMD: interrupted` and
    the shell's status 130 instead of a traceback (every write is atomic,
    so what was written stays whole)."""

    def checked(args: list[str]) -> int:
      quiet_libraries()
      try:
        return main(args) or 0
      except app.UsageError as err:
        return self.usage_error(err)
      except KeyboardInterrupt:
        print(f"{self.program}: interrupted", file=sys.stderr)
        return INTERRUPTED

    self.flags.unparse_flags()
    app.run(checked, argv=argv, flags_parser=self.parse)
    raise AssertionError("app.run returned")  # it always exits


@contextlib.contextmanager
def handling(numbers: Sequence[int], handler) -> Iterator[None]:
  """`handler` for the signals `numbers` while the block runs, then the
  previous handlers again. In the main thread only: elsewhere Python
  cannot set handlers, and the caller's handling stays."""
  previous = {}
  if threading.current_thread() is threading.main_thread():
    for number in numbers:
      previous[number] = signal.signal(number, handler)
  try:
    yield
  finally:
    for number, old in previous.items():
      signal.signal(number, old)


def sigint_unless_ignored() -> tuple[int, ...]:
  """`(SIGINT,)`, or `()` where SIGINT is ignored (a shell's background
  job, nohup): the signals a command's own Ctrl-C handling may take over,
  so that an ignored SIGINT stays ignored in every command."""
  ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
  return () if ignored else (signal.SIGINT,)


def exit_on_interrupt(program: str) -> contextlib.AbstractContextManager:
  """While the block runs, Ctrl-C ends the process at once: one line,
  status 130.

  Python's KeyboardInterrupt is not safe in a command. Raised during an
  import (JAX, its plugins and the model's modules load for seconds), a C
  extension turns it into an ImportError, which a library's optional-import
  fallback swallows, or it leaves a half-initialised module that fails
  later with an unrelated error; raised in a garbage-collector callback
  (JAX runs one on every collection) it is only printed as "Exception
  ignored". The command then died with a traceback or ran on as if Ctrl-C
  had not been pressed. Exiting at once loses nothing: every write is
  atomic (a temporary name, then a rename) and locks are `flock`s, which
  the kernel drops. Code that stops gracefully sets its own handler for
  its loop (`--watch`, the viewer) with `handling`. An ignored SIGINT (a
  background job) stays ignored.

  Args:
    program: `"jaxsc CMD"`, for the one line printed on stderr.
  """
  if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
    return contextlib.nullcontext()
  line = f"{program}: interrupted\n".encode()

  def exit_now(signum, frame):
    del signum, frame
    os.write(2, line)
    os._exit(INTERRUPTED)

  return handling((signal.SIGINT,), exit_now)


def mug_with_handle(seed: int, tries: int = 50):
  """`(seed, shape)` of the first procedural mug from `seed` on that has a
  handle (`jaxsc demo`, `jaxsc figure`)."""
  from jaxsc.shapes import mugs

  for offset in range(tries):
    shape = mugs.make_mug(seed + offset)
    if shape.handle_mesh is not None:
      return seed + offset, shape
  raise app.UsageError(f"--seed={seed}: no mug with a handle among seeds "
                       f"{seed}..{seed + tries - 1}")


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
  views: flags.FlagHolder
  objects: flags.FlagHolder

  def selection(self) -> dict:
    """`view_batches`' view selection keywords: `distribution`, `objects`."""
    return {"distribution": self.views.value,
            "objects": None if self.objects.value == "all"
            else self.objects.value}

  def describe(self) -> str:
    """The selection in words, after "N of M views"."""
    text = ("" if self.views.value == "all"
            else f" drawn from the {self.views.value} distribution")
    if self.objects.value != "all":
      text += f" of the novel-instance {self.objects.value} objects"
    return text


def define_split_flags(command: Command, *, split: str) -> SplitFlags:
  """Defines `--dataset --protocol --split --output --max_views
  --batch_size --augment --seed --views --objects` (`jaxsc evaluate`,
  `jaxsc sweep`).

  Args:
    command: the command.
    split: the default split ("test" to evaluate, "val" to tune).
  """
  define = command.define
  return SplitFlags(
    dataset=define("string", "dataset", None, "dataset directory",
                   required=True),
    protocol=define("enum", "protocol", "view",
                    "novel views of training objects, or novel instances",
                    enum_values=["view", "instance", "novel_view",
                                 "novel_instance"]),
    split=define("enum", "split", split, "dataset split",
                 enum_values=["train", "val", "test"]),
    output=command.output(required=True),
    max_views=define("integer", "max_views", None,
                     "use at most N views, evenly spread over the split; "
                     "default all", lower_bound=1),
    batch_size=command.batch_size(),
    augment=define("bool", "augment", True,
                   "Algorithm 1's noise on the inputs, as the official "
                   "evaluation"),
    seed=command.seed("seed of the inputs and sampling"),
    quiet=command.quiet,
    views=define("enum", "views", "all",
                 "which views of the split: all, or only those drawn from "
                 "the uniform view distribution (the paper's) or from the "
                 "handle-hidden one", enum_values=["all", "uniform",
                                                   "hidden"]),
    objects=define("enum", "objects", "all",
                   "only the views of the objects of this novel-instance "
                   "split; --protocol=view --objects=train: new views of "
                   "the objects a novel-instance model was trained on",
                   enum_values=["all", "train", "val", "test"]))


def split_views(split_flags: SplitFlags, log: Callable[[str], None]
                ) -> tuple[str, int, int] | None:
  """`(protocol, views in the split, views to use)`, or None after logging
  why the dataset cannot serve them."""
  from jaxsc.data.dataset import DatasetError
  from jaxsc.evaluation import views

  protocol = views.protocol_name(split_flags.protocol.value)
  try:
    total = len(views.split_positions(
      split_flags.dataset.value, protocol, split_flags.split.value,
      **split_flags.selection()))
  except DatasetError as err:
    log(f"error: --dataset: {err}")
    return None
  views = len(views.select_views(total, split_flags.max_views.value))
  if not views:
    log(f"error: --dataset {split_flags.dataset.value}: the {protocol} "
        f"{split_flags.split.value} split holds no view"
        + split_flags.describe())
    return None
  return protocol, total, views
