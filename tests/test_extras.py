"""The install's optional parts (pyproject.toml's extras; runtime/extras.py).

Each check runs in a fresh interpreter in which the extras' modules cannot be imported
(`sys.modules[name] = None` makes `import name` raise ModuleNotFoundError, as on a machine
where the extra is not installed): the core commands work, every core module imports, and a
command that needs an extra says which one in one line, exit 2, no traceback.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.extras import COMMAND_EXTRAS, EXTRA_MODULES, extra_of_module, missing_extra_line

REPO = Path(__file__).resolve().parents[1]
ALL_EXTRAS = tuple(m for mods in EXTRA_MODULES.values() for m in mods)

_RUN = """
import sys
blocked = sys.argv[1].split(",") if sys.argv[1] else []
for name in blocked:
    sys.modules[name] = None  # as if not installed
prog, argv = sys.argv[2], sys.argv[3:]
if prog == "sitl":
    from sitl.cli import main
elif prog == "gcs":
    from gcs.cli import main
else:
    raise SystemExit(f"unknown program {prog}")
sys.exit(main(argv))
"""


def _run(blocked: tuple[str, ...], prog: str, *argv: str, cwd: Path, timeout_s: float = 240.0):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-c", _RUN, ",".join(blocked), prog, *argv], capture_output=True,
                          text=True, timeout=timeout_s, cwd=cwd, env=env)


def _one_line(out, extra: str, command: str) -> None:
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert "Traceback" not in out.stderr, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"{command}: needs the {extra} extra") and f"pip install -e '.[{extra}]'" in lines[0]


#: each study command with one of the studies extra's modules missing, the modules taken in turn,
#: so every command and every module is refused once (a process start each, not one per pair)
_COMMAND_MODULE = [(c, EXTRA_MODULES["studies"][i % len(EXTRA_MODULES["studies"])])
                   for i, c in enumerate(sorted(COMMAND_EXTRAS))]


def test_every_module_of_the_studies_extra_is_paired_with_a_command() -> None:
    assert {m for _, m in _COMMAND_MODULE} == set(EXTRA_MODULES["studies"])


@pytest.mark.parametrize("command,module", _COMMAND_MODULE)
def test_a_study_command_without_its_extra_says_which_to_install(tmp_path, command, module):
    spec = tmp_path / "c.toml"
    spec.write_text('scenario = "paper-1"\ncontrollers = ["pid"]\npresets = ["paper"]\nseeds = [1]\n')
    words = command.split()[1:]
    args = {"campaign": [str(spec), "--out", str(tmp_path / "out")],
            "tune": ["--controller", "pid", "--scenario", "paper-1", "--trials", "2",
                     "--out", str(tmp_path / "t.toml")],
            "margins": ["--controller", "pid", "--json"],
            "edge": ["--controller", "pid", "--param", "SIM_MOTOR_TAU", "--from", "0.02", "--to", "0.2", "--json"],
            "study": [str(spec), "--out", str(tmp_path / "out")],
            "rejection": ["--controller", "pid", "--json"],
            }[words[0]]
    out = _run((module,), "sitl", *words, *args, cwd=tmp_path)
    _one_line(out, "studies", command)
    assert f"'{module}'" in out.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "t.toml").exists()  # nothing started


@pytest.mark.parametrize("argv,command", [
    (("fly", "--lockstep", "--scenario", "paper-1", "--foxglove", "0"), "gcs fly"),
    (("--foxglove", "0"), "gcs"),  # the TUI
])
def test_foxglove_without_its_extra_says_which_to_install(tmp_path, argv, command):
    out = _run(("foxglove",), "gcs", *argv, "--log-dir", str(tmp_path / "logs"), cwd=tmp_path)
    _one_line(out, "foxglove", command)
    assert not (tmp_path / "logs").exists()  # refused before anything flew


def test_every_core_module_imports_without_the_extras(tmp_path):
    """Every module but the studies' and Foxglove's front end imports with no extra installed."""
    probe = """
import importlib, json, pkgutil, sys
for name in sys.argv[1].split(","):
    sys.modules[name] = None
skip = ("sitl.studies", "gcs.foxglove", "sitl.__main__", "gcs.__main__")
failed, done = {}, 0
for pkg in ("protocol", "logio", "runtime", "sitl", "gcs"):
    mod = importlib.import_module(pkg)
    for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
        if info.name.startswith(skip):
            continue
        try:
            importlib.import_module(info.name)
            done += 1
        except ImportError as exc:
            failed[info.name] = str(exc)
print(json.dumps({"failed": failed, "done": done}))
"""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", probe, ",".join(ALL_EXTRAS)], capture_output=True, text=True,
                          timeout=240, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["failed"] == {} and out["done"] > 50


def test_the_core_commands_work_without_the_extras(tmp_path):
    """`sitl sim` (the flight's metrics), `gcs fly` in lockstep (an embedded SITL) and `gcs report`
    of what they wrote, with none of the extras' modules importable (a 3 s step scenario)."""
    (tmp_path / "step.toml").write_text('name = "step"\nduration_s = 3.0\n[[setpoint]]\naxis = "roll"\n'
                                        'kind = "step"\nstart_s = 0.5\nvalue_deg = 10.0\n')
    sim = _run(ALL_EXTRAS, "sitl", "sim", "--scenario", "step.toml", "--controller", "pid", "--json",
               "--log-dir", str(tmp_path / "sim"), cwd=tmp_path)
    assert sim.returncode == 0, sim.stderr
    (run,) = json.loads(sim.stdout)["runs"]
    assert run["controller"] == "pid" and run["complete"] and "max_abs_error_true_deg" in run["metrics"]
    fly = _run(ALL_EXTRAS, "gcs", "fly", "--lockstep", "--scenario", "step.toml", "--json",
               "--log-dir", str(tmp_path / "fly"), cwd=tmp_path)
    assert fly.returncode == 0, fly.stderr
    assert json.loads(fly.stdout)["runs"]
    (recording,) = (tmp_path / "fly").glob("gcs-*.mcap")
    report = _run(ALL_EXTRAS, "gcs", "report", str(recording), "--out", str(tmp_path / "report"), cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    assert list((tmp_path / "report").glob("*.png"))  # matplotlib is core: the report's figures


def test_missing_extra_line_names_only_the_extras_modules():
    assert extra_of_module("scipy.interpolate") == "studies" and extra_of_module("foxglove.websocket") == "foxglove"
    assert extra_of_module("numpy") is None and extra_of_module(None) is None
    err = ModuleNotFoundError("No module named 'optuna'", name="optuna")
    assert missing_extra_line("sitl tune", err) == (
        "sitl tune: needs the studies extra (no module 'optuna'): pip install -e '.[studies]'")
    assert missing_extra_line("sitl sim", ModuleNotFoundError("x", name="numpy")) is None  # a real fault
    assert missing_extra_line("sitl sim", ImportError("cannot import name 'x'")) is None
