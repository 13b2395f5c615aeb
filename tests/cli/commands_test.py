"""Every `jaxsc` command through the one builder (`jaxsc/cli/command.py`):
help, usage errors, shared flags, `--version`, and `jaxsc train`'s config
and override errors. Run in-process through `jaxsc.cli.main.run`; one run
in a subprocess shows that a usage error prints no traceback there either.
"""

import importlib
import os
import re
import signal
import subprocess
import sys
import time

import completion_helpers
import pytest

import jaxsc
from jaxsc.cli import command, main
from jaxsc.cli import train as train_cli
from jaxsc.train import config as config_lib


def _run(*args):
  """The exit status of `jaxsc ARGS`, run in-process."""
  return completion_helpers.run_command(main.run, "jaxsc", *args)


def _flags(name):
  return importlib.import_module(main.COMMANDS[name][0]).COMMAND.flags


def _one_usage_line(name, err):
  assert "Traceback" not in err
  lines = err.splitlines()
  assert len(lines) == 1, err
  assert lines[0].startswith(f"jaxsc {name}: "), err
  assert lines[0].endswith("Try --help."), err
  return lines[0]


@pytest.mark.parametrize("name", list(main.COMMANDS))
def test_help_shows_the_docstring_and_every_flag(name, capsys):
  assert _run(name, "--help") == 0
  out = capsys.readouterr().out
  assert out.startswith(f"`jaxsc {name}`")
  assert "flags:" in out
  values = _flags(name)
  for key in values:
    flag = values[key]
    assert re.search(rf"--(\[no\])?{flag.name}\b", out), (name, flag.name)
  if name not in _READ_ONLY:
    assert "\n  -o, --" in out  # every other command writes something


# Commands that write nothing, so have no -o/--output.
_READ_ONLY = ("view",)

# One usage error of each command (besides the unknown flag below).
_USAGE_ERRORS = {
  "demo": (["extra_argument"], "unexpected arguments"),
  "complete": (["-o", "out"], "give at least one INPUT"),
  "views": (["--num_mugs=9"], "num_mugs"),
  "data": ([], "give --output"),
  "figure": ([], "give --output"),
  "train": (["--workdir=w"], "give --config"),
  "evaluate": (["--dataset=d", "--output=o"], "give at least one --model"),
  "sweep": (["--dataset=d", "--output=o", "--seed=x"], "--seed=x"),
  "view": ([], "give one result folder"),
}


@pytest.mark.parametrize("name", list(main.COMMANDS))
def test_usage_errors_print_one_line_and_exit_2(name, capsys, tmp_path,
                                                monkeypatch):
  monkeypatch.chdir(tmp_path)
  args, problem = _USAGE_ERRORS[name]
  assert _run(name, *args) == 2
  assert problem in _one_usage_line(name, capsys.readouterr().err)
  assert _run(name, "--no_such_flag") == 2
  assert "no_such_flag" in _one_usage_line(name, capsys.readouterr().err)
  assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("name", list(main.COMMANDS))
def test_shared_flags_have_one_default(name):
  values = _flags(name)
  assert values["quiet"].default is False
  if name not in _READ_ONLY:
    assert "o" in values  # -o/--output (train: -o/--workdir, --output)
  if "seed" in values:
    assert values["seed"].default == command.SEED == 0
  if "batch_size" in values:
    # complete leaves it to the backend (completion.default_batch_size).
    want = None if name == "complete" else command.BATCH_SIZE
    assert values["batch_size"].default == want


@pytest.mark.parametrize("flag", ["--version", "-V"])
def test_version(flag, capsys):
  assert _run(flag) == 0
  assert capsys.readouterr().out == f"jaxsc {jaxsc.__version__}\n"


def test_no_command_is_a_usage_error(capsys):
  assert _run() == 2
  assert "usage: jaxsc COMMAND" in capsys.readouterr().err
  assert _run("banana") == 2
  assert "unknown command 'banana'" in capsys.readouterr().err


@pytest.mark.parametrize("args, problem", [
  (["--config=/no/such/config.py"], "does not exist"),
  (["--config=no_such_name"], "known: "),
  (["--config=tiny:colour=red"], "unknown config argument 'colour'"),
  (["--config=tiny", "--config.train.batchsize=8"],
   "--config.train.batchsize: no such config key (did you mean "
   "train.batch_size?)"),
  (["--config=tiny", "--config.train.num_steps=many"],
   "--config.train.num_steps=many: not an integer"),
  (["--config=tiny", "--config.train.scale_lr=maybe"], "not a bool"),
  (["--config=tiny", "--config.model=3"], "is a section"),
  (["--config=tiny", "--config.train.num_steps"], "needs a value"),
  (["--config=tiny", "--config.data.source=views"], "data.directory"),
  (["--config=tiny", "--config.train.num_steps=0"], "num_steps must be"),
])
def test_train_config_errors(args, problem, tmp_path, capsys):
  workdir = tmp_path / "run"
  assert _run("train", *args, f"--workdir={workdir}") == 2
  assert problem in _one_usage_line("train", capsys.readouterr().err)
  assert not workdir.exists()


def test_train_from_a_model_of_another_architecture_is_a_usage_error(
    tmp_path, capsys):
  workdir = tmp_path / "run"
  assert _run("train", "--config=tiny", "--config.train.init_from=trinary",
              f"--workdir={workdir}") == 2
  line = _one_usage_line("train", capsys.readouterr().err)
  assert "trinary.npz: the file holds another model" in line
  assert "--config.model.num_classes=3 (the run has 1)" in line
  assert not (workdir / "config.json").exists()


def test_train_overrides_are_typed_by_the_config():
  config = config_lib.build_config("tiny")
  texts = {"train.num_steps": "7", "train.learning_rate": "1e-3",
           "train.scale_lr": "True", "data.source": "synthetic",
           "model.sizes.unet_channels": "(8, 16,32)", "num_devices": "none",
           "train.b1": "0"}
  typed = {k: train_cli.parse_override(config, k, v)
           for k, v in texts.items()}
  assert typed == {"train.num_steps": 7, "train.learning_rate": 1e-3,
                   "train.scale_lr": True, "data.source": "synthetic",
                   "model.sizes.unet_channels": (8, 16, 32),
                   "num_devices": None, "train.b1": 0.0}
  assert type(typed["train.b1"]) is float
  loaded = config_lib.load_config("tiny", typed)
  assert loaded.model.sizes.unet_channels == (8, 16, 32)
  assert train_cli.parse_override(config, "num_devices", "2") == 2


def test_train_collects_both_override_forms():
  cmd = train_cli.COMMAND
  rest = cmd._take_overrides(["p", "--config=tiny", "--config.seed", "-3",
                              "--config.train.num_steps=2", "-o", "w"])
  assert rest == ["p", "--config=tiny", "-o", "w"]
  assert cmd.overrides == {"seed": "-3", "train.num_steps": "2"}


def test_usage_error_in_a_subprocess_prints_no_traceback(tmp_path):
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  result = subprocess.run(
    [sys.executable, "-m", "jaxsc.cli.main", "train", "--config=tiny",
     f"--workdir={tmp_path / 'run'}", "--config.train.batch_size=eight"],
    capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
  assert result.returncode == 2
  line = _one_usage_line("train", result.stderr)
  assert "train.batch_size=eight: not an integer" in line


def test_ctrl_c_is_one_line_and_status_130(capsys):
  cmd = command.Command("probe", "probe: a test command.")

  def interrupted(argv):
    raise KeyboardInterrupt  # as Ctrl-C during a model load

  with pytest.raises(SystemExit) as exit_:
    cmd.run(interrupted, ["jaxsc probe"])
  assert exit_.value.code == command.INTERRUPTED == 130
  err = capsys.readouterr().err
  assert err.strip() == "jaxsc probe: interrupted" and "Traceback" not in err


def test_ctrl_c_during_start_up_stops_the_command(tmp_path):
  # Ctrl-C while JAX and the model load used to die in a traceback (an
  # extension turned the KeyboardInterrupt into an ImportError) or, a
  # moment later, be swallowed by an optional-import fallback: the watch
  # then ran on. Start-up takes seconds, so each delay lands in another
  # stage of it, or in the watch itself, which stops cleanly with 0.
  watched = tmp_path / "in"
  watched.mkdir()
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  for i, delay in enumerate((0.5, 1.5, 3.0)):
    process = subprocess.Popen(
      completion_helpers.terminal_command(
        "complete", "--watch", str(watched), "-o", str(tmp_path / f"out{i}"),
        "--quiet"),
      stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(delay)
    process.send_signal(signal.SIGINT)
    try:
      _, err = process.communicate(timeout=60)
    except subprocess.TimeoutExpired:
      process.kill()
      tail = process.communicate()[1][-2000:]
      raise AssertionError(f"Ctrl-C after {delay} s did not stop the "
                           f"command: {tail}") from None
    assert "Traceback" not in err, err
    if process.returncode != 0:  # 0: the watch was running and stopped
      assert process.returncode in (command.INTERRUPTED, -signal.SIGINT), err
      assert err.strip().splitlines()[-1] == "jaxsc complete: interrupted"


@pytest.mark.parametrize("value, problem", [
  ("0.5,0.5", "expected three fractions"),
  ("0.8,0.1,x", "expected three numbers"),
  ("0.8,0.1,0.2", "summing to 1"),
])
@pytest.mark.parametrize("flag", ["view_split", "instance_split"])
def test_data_refuses_a_bad_split(flag, value, problem, capsys, tmp_path,
                                  monkeypatch):
  monkeypatch.chdir(tmp_path)
  assert _run("data", "-o", "ds", f"--{flag}={value}") == 2
  line = _one_usage_line("data", capsys.readouterr().err)
  assert problem in line and flag in line
  assert os.listdir(tmp_path) == []
