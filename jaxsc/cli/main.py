"""The `jaxsc` console script: `jaxsc COMMAND [--flags]`, `jaxsc --version`.

Each command is an absl app in its own module of `jaxsc.cli`, built by
`jaxsc.cli.command`; this module only picks the module and hands it the
remaining arguments, so importing the package for one command never pays
for the others. It turns on JAX's persistent compilation cache first
(`jaxsc.cli.compile_cache`): the CLI's, never the library's.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

from jaxsc.cli import command, compile_cache

# Command name -> (module, one-line help). Explicit, so `jaxsc --help` lists
# exactly what exists.
COMMANDS = {
  "demo": ("jaxsc.cli.demo", "complete a synthetic mug view, no data needed"),
  "complete": ("jaxsc.cli.complete", "complete your own depth data"),
  "views": ("jaxsc.cli.views", "synthesize partial views and a picture"),
  "data": ("jaxsc.cli.data", "write a training dataset to disk"),
  "figure": ("jaxsc.cli.figure", "draw a view's uncertain region (Fig. 1)"),
  "train": ("jaxsc.cli.train", "train a model from a config"),
  "evaluate": ("jaxsc.cli.evaluate", "score a model on a dataset split"),
  "sweep": ("jaxsc.cli.sweep", "tune thresholds on a validation split"),
  "view": ("jaxsc.cli.view", "look at a result folder in the browser"),
}


def _usage() -> str:
  lines = ["usage: jaxsc COMMAND [--flags]    (jaxsc --version: the "
           "version)", "", "commands:"]
  for name, (module, text) in COMMANDS.items():
    if importlib.util.find_spec(module) is not None:
      lines.append(f"  {name:<10} {text}")
  lines.append("")
  lines.append("`jaxsc COMMAND --help` lists a command's flags.")
  return "\n".join(lines)


def run(argv: list[str] | None = None) -> None:
  """Entry point of the console script."""
  argv = list(sys.argv if argv is None else argv)
  if len(argv) < 2:
    print(_usage(), file=sys.stderr)
    sys.exit(2)
  if argv[1] in ("-h", "--help", "help"):
    print(_usage())
    sys.exit(0)
  if argv[1] in ("-V", "--version"):
    import jaxsc

    print(f"jaxsc {jaxsc.__version__}")
    sys.exit(0)
  name = argv[1]
  entry = COMMANDS.get(name)
  if entry is None or importlib.util.find_spec(entry[0]) is None:
    print(f"jaxsc: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
    sys.exit(2)
  with command.exit_on_interrupt(f"jaxsc {name}"):
    # Before the command's imports, so before its first compilation.
    compile_cache.enable()
    module = importlib.import_module(entry[0])
    module.run([f"jaxsc {name}"] + argv[2:])


if __name__ == "__main__":
  run()
