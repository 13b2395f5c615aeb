"""The committed default models reproduce what the README says they print.

The README quotes `jaxsc demo` for each committed model (a block starting
`model <name>:<id>, method <method>, ...`). This runs the same command and
compares every number: the model id pins the weights, the IoUs must agree
to 0.01 and Chamfer-L1 x100 to 0.05 (other CPUs round differently near the
thresholds; the demo itself is seeded).
"""

import pathlib
import re

import pytest

from jaxsc.cli import demo
from jaxsc.completion import model as model_lib

_README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
_HEADER = re.compile(r"^model (\w+):(\w+), method (\w+), tau ([\d.]+), "
                     r"tau_u ([\d.]+)$")


def _readme_blocks():
  """`(header match, {view: [occ, unc, cd, status]})` per quoted demo."""
  lines = _README.read_text().splitlines()
  blocks = []
  for i, line in enumerate(lines):
    match = _HEADER.match(line.strip())
    if match:
      rows = {}
      for row in lines[i + 2:i + 2 + len(demo.VIEWS)]:
        name, *values = row.split()
        rows[name] = values
      blocks.append((match, rows))
  return blocks


def _run_demo(tmp_path, name, method, capsys):
  try:
    demo.run(["jaxsc demo", "-o", str(tmp_path), "--model", name,
              "--method", method, "--nopreview", "--quiet"])
  except SystemExit as exit_:
    assert exit_.code == 0
  return capsys.readouterr().out.splitlines()


def test_the_readme_quotes_every_committed_model():
  names = {m.group(1) for m, _ in _readme_blocks()}
  committed = {p.stem for p in model_lib.ASSET_DIR.glob("*.npz")}
  assert committed and committed <= names


@pytest.mark.parametrize("block", _readme_blocks(),
                         ids=lambda b: b[0].group(1))
def test_committed_model_prints_what_the_readme_says(block, tmp_path,
                                                     capsys):
  header, rows = block
  name, model_id, method = header.group(1, 2, 3)
  out = _run_demo(tmp_path, name, method, capsys)
  got = _HEADER.match(out[0])
  assert got is not None, out[0]
  assert got.group(2) == model_id, "the committed weights changed"
  assert got.group(4, 5) == header.group(4, 5)
  # Whatever the README says, a committed model completes the demo's mug:
  # the voxel baselines are capped by their grids (docs/baselines.md).
  floor = {"mc_dropout": 0.2, "vae": 0.2}.get(
    model_lib.load_model(name).arch, 0.5)
  assert all(float(line.split()[1]) >= floor for line in out[2:]), out
  for line in out[2:]:
    view, *values = line.split()
    expected = rows[view]
    assert values[3] == expected[3]
    for value, want, tolerance in zip(values[:3], expected[:3],
                                      (0.01, 0.01, 0.05), strict=True):
      if want == "n/a":
        assert value == "n/a"
      else:
        assert float(value) == pytest.approx(float(want), abs=tolerance)
