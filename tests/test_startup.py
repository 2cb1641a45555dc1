"""udit starts quickly: the command line parses its flags before it imports torch or Lightning, so
``udit --help``, a tool's ``--help`` and a refused flag answer at once (benchmarks/startup.py
measures how fast)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

import udit

HEAVY = ("torch", "lightning", "robosuite", "mujoco", "h5py", "wandb")


def loaded_after(code: str) -> list[str]:
    """The heavy packages a fresh interpreter holds after running ``code``."""
    probe = f"import sys\n{code}\nprint('loaded:', *(m for m in {HEAVY!r} if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.splitlines()[-1].split()[1:]


def test_importing_the_command_line_imports_no_torch_or_lightning() -> None:
    assert loaded_after("import udit.cli") == []


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["eval", "--help"], ["serve", "--help"],
                                  ["grid", "--help"], ["grid", "report", "--help"], ["collect", "--help"],
                                  ["export", "--help"], ["data", "--help"], ["data", "info", "--help"],
                                  ["configs"], ["configs", "copy", "--help"], ["fit", "--help"], ["test", "-h"]])
def test_help_and_version_answer_before_any_heavy_import(args: list[str]) -> None:
    code = f"from udit.cli import main\ntry:\n    main({args!r})\nexcept SystemExit as e:\n    assert not e.code\n"
    assert loaded_after(code) == []


def test_version_and_an_unknown_command(udit_here: Callable, tmp_path: Path) -> None:
    done = udit_here("--version", cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == f"udit {udit.__version__}"
    for command in ("predict", "evaluate"):
        done = udit_here(command, "--ckpt_path", "x.ckpt", cwd=tmp_path)
        assert done.returncode == 2 and done.stderr.strip().splitlines() == [
            f"udit: error: {command!r} is not a udit command; the commands are fit, validate, test, eval, export, "
            "serve, collect, data, configs, params, grid (udit --help says what each does)"]
    assert list(tmp_path.iterdir()) == []


def test_a_tools_help_shows_defaults_and_groups_its_flags(udit_here: Callable, tmp_path: Path) -> None:
    text = udit_here("eval", "--help", cwd=tmp_path).stdout
    assert "episodes, each from its own seed (default: 50)" in " ".join(text.split())
    assert "\nvideos:\n" in text and "\nsampling:\n" in text and "(default: None)" not in text
    grid = udit_here("grid", "--help", cwd=tmp_path).stdout
    assert "\nSLURM:\n" in grid and "SLURM job (default: 8)" in " ".join(grid.split())


def test_a_reader_that_leaves_early_gets_no_traceback(tmp_path: Path) -> None:
    """`udit configs | head -3`: the pipe closes before udit has written; it ends as SIGPIPE would, quietly."""
    proc = subprocess.Popen([sys.executable, "-m", "udit.cli", "configs"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=tmp_path)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # long before the interpreter has started
    assert proc.stderr.read() == b"" and proc.wait(timeout=60) == 141
