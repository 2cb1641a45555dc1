"""A run is easy to find and cheap on disk: ``udit fit`` says where it writes, its wandb run is named
after it, checkpoints with the same bytes are one file with several names, and wandb's ``auto``
mode asks the server the environment names, at its own port."""

from __future__ import annotations

import logging
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from udit.errors import UditError
from udit.training.cli import UditCLI
from udit.training.runs import AtomicCheckpointIO, wandb_logger, wandb_mode


def checkpoint(step: int, value: float, bookkeeping: str = "") -> dict:
    return {"global_step": step, "state_dict": {"w": torch.full((64,), value)}, "callbacks": {"best": bookkeeping}}


def test_the_checkpoints_of_one_step_are_one_file_and_a_new_step_leaves_them(tmp_path: Path) -> None:
    io = AtomicCheckpointIO()
    epoch, best, last = (tmp_path / n for n in ("epoch0004-step000005.ckpt", "best-step000005.ckpt", "last.ckpt"))
    io.save_checkpoint(checkpoint(5, 1.0), epoch)
    io.save_checkpoint(checkpoint(5, 1.0, "best-step000005.ckpt"), best)  # the callbacks' bookkeeping moves on
    io.save_checkpoint(checkpoint(5, 1.0, "best-step000005.ckpt, last.ckpt"), last)
    assert epoch.stat().st_ino == best.stat().st_ino == last.stat().st_ino and last.stat().st_nlink == 3
    assert torch.load(epoch, weights_only=True)["callbacks"] == {"best": "best-step000005.ckpt, last.ckpt"}
    weights = tmp_path / "weights-step000005.ckpt"  # another kind of checkpoint (weights only): its own file
    io.save_checkpoint({"global_step": 5, "state_dict": {"w": torch.ones(64)}}, weights)
    assert weights.stat().st_ino != last.stat().st_ino and last.stat().st_nlink == 3
    io.save_checkpoint(checkpoint(10, 3.0), last)  # last.ckpt moves on; the step-5 names keep their file
    assert torch.load(epoch, weights_only=True)["state_dict"]["w"][0] == 1.0 and epoch.stat().st_nlink == 2
    assert torch.load(last, weights_only=True)["global_step"] == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "best-step000005.ckpt", "epoch0004-step000005.ckpt", "last.ckpt", "weights-step000005.ckpt"]


@pytest.mark.slow
def test_a_50_step_run_writes_no_two_files_with_the_same_bytes_and_says_where_it_is(
        lift_hdf5: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    runs = tmp_path / "runs"
    with caplog.at_level(logging.INFO):
        UditCLI(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(runs), "--model.width", "16",
                 "--model.head_dim", "8", "--model.horizon", "16", "--data.batch_size", "32",
                 "--trainer.max_steps", "50", "--rollout.every_n_epochs", "5", "--rollout.n_episodes", "1",
                 "--rollout.max_steps", "8", "--rollout.n_videos", "0", "--wandb.mode", "disabled",
                 "--trainer.enable_progress_bar", "false"])
    folder = runs / "version_0" / "checkpoints"
    names = sorted(p.name for p in folder.glob("*.ckpt"))
    assert "last.ckpt" in names and any(n.startswith("best-") for n in names) and len(names) >= 3, names
    files: dict[bytes, set[int]] = {}
    for path in folder.glob("*.ckpt"):
        files.setdefault(path.read_bytes(), set()).add(path.stat().st_ino)
    assert all(len(inodes) == 1 for inodes in files.values())  # the same bytes: one file
    assert len(files) < len(names)  # and some names share one
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("run: ")]
    assert said == [f"run: {runs / 'version_0'} (a new run)",
                    f"run: {runs / 'version_0'} (last.ckpt at step 50; udit eval --ckpt_path {folder / 'last.ckpt'} "
                    "scores it)"]


def test_an_unnamed_wandb_run_is_named_after_its_folder(tmp_path: Path) -> None:
    run = tmp_path / "udit_lift" / "version_3"
    run.mkdir(parents=True)
    assert wandb_logger(run, "udit", None, "disabled", None, [], resume=False)._wandb_init["name"] == (
        "udit_lift/version_3")
    assert wandb_logger(run, "udit", "mine", "disabled", None, [], resume=True)._wandb_init["name"] == "mine"


@pytest.fixture
def listener() -> Iterator[int]:
    """A port something listens on, on loopback (a self-hosted wandb server's stand-in)."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        yield server.getsockname()[1]


def free_port() -> int:
    with socket.create_server(("127.0.0.1", 0)) as server:
        return server.getsockname()[1]


def test_wandb_auto_asks_the_server_at_the_port_its_url_names(listener: int, monkeypatch: pytest.MonkeyPatch,
                                                                tmp_path: Path) -> None:
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("NETRC", str(tmp_path / "none"))
    monkeypatch.setenv("WANDB_API_KEY", "x" * 40)
    monkeypatch.setenv("WANDB_BASE_URL", f"http://127.0.0.1:{listener}")
    assert wandb_mode("auto") == "online"
    monkeypatch.setenv("WANDB_BASE_URL", f"http://127.0.0.1:{free_port()}")  # nothing answers there
    assert wandb_mode("auto") == "offline"
    monkeypatch.delenv("WANDB_API_KEY")
    monkeypatch.setenv("WANDB_BASE_URL", f"http://127.0.0.1:{listener}")
    assert wandb_mode("auto") == "offline"  # reachable, but not logged in: never a prompt
    (tmp_path / "netrc").write_text("machine 127.0.0.1 login user password " + "y" * 40 + "\n")
    monkeypatch.setenv("NETRC", str(tmp_path / "netrc"))
    assert wandb_mode("auto") == "online"  # logged in through ~/.netrc, for that host
    monkeypatch.setenv("WANDB_BASE_URL", "http://127.0.0.1:99999")
    with pytest.raises(UditError, match=r"^WANDB_BASE_URL=http://127.0.0.1:99999: not a URL with a valid port$"):
        wandb_mode("auto")
    monkeypatch.setenv("WANDB_MODE", "disabled")
    assert wandb_mode("auto") == "disabled"


@pytest.mark.slow
@pytest.mark.parametrize("val_every", [3, 2], ids=["no-validation-there", "validated-there"])
def test_a_run_resumed_from_an_epochs_end_keeps_its_epochs_steps(val_every: int, lift_hdf5: Path,
                                                                 tmp_path: Path) -> None:
    """A last.ckpt written at the end of an epoch (the scheduled save, or a rollout that SIGTERM cut
    short) resumes there, whether or not that epoch validated: the next epochs end at the same steps
    as in a run never stopped, so the rollouts and checkpoints of a resumed run are an uninterrupted
    one's. (The first run's last epoch is its 2nd: validated at every 2nd epoch, not at every 3rd.)"""
    from test_cli import tiny

    runs = tmp_path / "runs"
    flags = tiny(lift_hdf5, runs, "--rollout.n_episodes", "0", "--wandb.mode", "disabled",
                 "--trainer.check_val_every_n_epoch", str(val_every), "--checkpoint.every_n_epochs", "1",
                 "--checkpoint.save_top_k", "-1")
    first = UditCLI([*flags, "--trainer.max_steps", "10"])
    per_epoch = first.trainer.num_training_batches
    assert 10 == 2 * per_epoch  # the run stopped at its 2nd epoch's end, where its last.ckpt was written
    UditCLI([*flags, "--trainer.max_steps", str(10 + 2 * per_epoch), "--ckpt_path", "last"])
    steps = sorted(int(p.stem.rsplit("step", 1)[1]) for p in (runs / "version_0" / "checkpoints").glob("epoch*.ckpt"))
    assert steps == list(range(per_epoch, 10 + 2 * per_epoch + 1, per_epoch))  # not one more batch at the resume
