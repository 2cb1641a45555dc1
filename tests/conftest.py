"""Shared fixtures: a small real Lift dataset made by udit's scripted expert, and quiet wandb."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from subprocess import CompletedProcess

import pytest

os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("MUJOCO_GL", "egl")

# Under pytest-xdist (README's test command) the workers share the machine's cores. Each worker's
# torch, and every udit process its tests start, takes its share of them, as `udit grid --jobs`
# splits them, instead of every worker's thread pool spinning on all of them.
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1:
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _workers)))


def shared_file(tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[Path], None]) -> Path:
    """A session's data file, made once for all of its pytest-xdist workers (each made its own before,
    a simulated collection apiece): under xdist every worker's temporary folder lies in one folder of
    this run, where the first worker makes the file while the others wait on its lock. Without xdist
    that folder would be shared with later runs, so the file is this process's own."""
    import filelock

    if "PYTEST_XDIST_WORKER" not in os.environ:
        out = tmp_path_factory.mktemp("data") / name
        make(out)
        return out
    out = tmp_path_factory.getbasetemp().parent / "shared-data" / name
    out.parent.mkdir(exist_ok=True)
    with filelock.FileLock(out.with_name(f"{name}.lock")):
        if not out.is_file():  # collect writes through a temporary name: a file here is whole
            make(out)
    return out


@pytest.fixture(scope="session")
def lift_hdf5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six scripted Lift demonstrations in the robomimic layout (5 train, 1 valid)."""
    from udit.sim.collect import collect

    return shared_file(tmp_path_factory, "lift6.hdf5", lambda out: collect("Lift", 6, out, seed=0, progress=False))


@pytest.fixture(scope="session")
def camera_hdf5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two scripted Lift demonstrations with 84 x 84 front and wrist camera images."""
    from udit.sim.collect import collect

    return shared_file(tmp_path_factory, "lift2_cams.hdf5", lambda out: collect(
        "Lift", 2, out, seed=0, progress=False, cameras=["agentview", "robot0_eye_in_hand"], image_size=84))


@pytest.fixture
def udit_here(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> Callable[..., CompletedProcess]:
    """``udit ARGS`` run in this process from folder ``cwd``, ended as a subprocess would be: its exit
    code, stdout and stderr. Without an interpreter start (about 5 s of imports on a 2-core CPU), for
    refusals that come before any work; what reaches a real stderr, signals and workers are tested
    with udit as a process."""
    from udit.cli import main

    def run(*args: str, cwd: Path) -> CompletedProcess:
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            main(list(args))
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        out = capsys.readouterr()
        return CompletedProcess(list(args), code, out.out, out.err)

    return run
