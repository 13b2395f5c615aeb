"""The repository as committed: no absolute path of the machine that made it."""

import pathlib
import re
import subprocess
import sys

_ROOT = pathlib.Path(__file__).resolve().parents[1]
# Absolute folders of a build machine or a user's home; /tmp is left to
# examples in help texts.
_MACHINE_PATH = re.compile(r"(?<![\w.~-])/(work|root|home|Users|opt|mnt)/")


def test_no_committed_file_names_a_machine_path():
  files = subprocess.run(["git", "ls-files"], cwd=_ROOT, check=True,
                         capture_output=True, text=True).stdout.split()
  if not files:  # not a git checkout (an sdist): nothing to check
    return
  offenders = []
  for name in files:
    path = _ROOT / name
    if path.suffix in (".png", ".npz", ".glb") or not path.is_file():
      continue
    if path == pathlib.Path(__file__).resolve():
      continue
    text = path.read_text(errors="replace")
    offenders += [f"{name}:{n}" for n, line in enumerate(text.splitlines(), 1)
                  if _MACHINE_PATH.search(line)]
  assert not offenders, offenders


def test_completing_and_saving_never_import_matplotlib():
  # Its import and figures took most of a preview's second; a process
  # that completes captures (and draws previews) does without it.
  code = ("import sys, jaxsc, jaxsc.cli.complete, jaxsc.completion.preview,"
          " jaxsc.completion.result;"
          "print('matplotlib' in sys.modules)")
  out = subprocess.run([sys.executable, "-c", code], cwd=_ROOT, check=True,
                       capture_output=True, text=True).stdout.strip()
  assert out == "False"


# A markdown link or image target: `](target)` or `](target "title")`.
_LINK = re.compile(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _relative_links(path: pathlib.Path) -> list[str]:
  text = path.read_text()
  return [target.split("#")[0] for target in _LINK.findall(text)
          if not re.match(r"[a-z]+:", target) and not target.startswith("#")]


def test_readme_and_docs_link_only_to_files_that_exist():
  pages = [_ROOT / "README.md", *sorted((_ROOT / "docs").glob("*.md"))]
  broken = [f"{page.relative_to(_ROOT)} -> {target}" for page in pages
            for target in _relative_links(page)
            if not (page.parent / target).exists()]
  assert not broken, broken
