"""One interrupt behaviour: Ctrl+C (a SIGINT to the terminal's whole process group) does what SIGTERM
does. udit fit saves last.ckpt at the step reached, keeps its run folder and exits 130; the tools stop
in one line with the shell's exit code for the signal; no worker prints a traceback. Real signals to
real udit processes, each sent once a marker in their output shows the work is under way."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

TRACEBACKS = ("Traceback", "KeyboardInterrupt", "BrokenPipeError", "Process ForkPoolWorker", "Process SpawnPoolWorker")


def _ctrl_c_live() -> None:
    """In the child, before udit starts: Ctrl+C at its default, as in a terminal. A test run started as
    a background job of a non-interactive shell (`cmd &` in a script) inherits SIGINT ignored, as POSIX
    has it, and udit rightly keeps an ignored SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Udit:
    """``udit ARGS`` as a process of its own session (so a signal to its group reaches its workers, as
    Ctrl+C in a terminal does), its stdout and stderr read together as they come."""

    def __init__(self, *args: str, cwd: Path) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "WANDB_MODE": "disabled"}
        self.proc = subprocess.Popen([sys.executable, "-m", "udit.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, start_new_session=True, env=env,
                                     preexec_fn=_ctrl_c_live)
        self.output = b""
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        while chunk := os.read(self.proc.stdout.fileno(), 65536):
            self.output += chunk

    @property
    def text(self) -> str:
        return self.output.decode(errors="replace")

    def wait_for(self, marker: str, timeout: float) -> None:
        deadline = time.time() + timeout
        while marker not in self.text:
            assert self.proc.poll() is None, f"ended before {marker!r}: {self.text[-2000:]}"
            assert time.time() < deadline, f"no {marker!r} in {timeout} s: {self.text[-2000:]}"
            time.sleep(0.2)

    def wait_for_count(self, n: int, total: int, timeout: float) -> None:
        """Until a progress bar has counted at least ``n`` of ``total``. Not the text "n/total": two
        workers often finish together, the bar goes 1, 3, 5, ..., and "2/40" first appeared as "32/40",
        as the collection ended, so the signal came after it and the test saw exit 0."""
        deadline = time.time() + timeout
        while max(map(int, re.findall(rf"(\d+)/{total}\b", self.text)), default=0) < n:
            assert self.proc.poll() is None, f"ended before {n}/{total}: {self.text[-2000:]}"
            assert time.time() < deadline, f"not {n}/{total} in {timeout} s: {self.text[-2000:]}"
            time.sleep(0.2)

    def wait_for_processes(self, n: int, timeout: float) -> None:
        """Until ``n`` processes of its group run (itself and its workers)."""
        deadline = time.time() + timeout
        while len(self.group()) < n:
            assert self.proc.poll() is None, f"ended before {n} processes ran: {self.text[-2000:]}"
            assert time.time() < deadline, f"not {n} processes in {timeout} s"
            time.sleep(0.2)

    def group(self) -> list[int]:
        pids = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == self.proc.pid and fields[0] != "Z":  # its process group, alive
                pids.append(int(stat.parent.name))
        return pids

    def signal_group(self, signum: int) -> None:
        os.killpg(self.proc.pid, signum)

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def end(self, timeout: float = 120) -> tuple[int, list[str]]:
        code = self.proc.wait(timeout=timeout)
        self.reader.join(timeout=10)
        # A progress bar redraws its line with carriage returns: each redraw is a line here.
        lines = [line.strip() for line in self.text.replace("\r", "\n").splitlines() if line.strip()]
        return code, lines


def udit_lines(lines: list[str]) -> list[str]:
    """The lines udit itself wrote, not its progress bars'."""
    return [line for line in lines if "it/s" not in line and "ep/s" not in line and "s/ep" not in line
            and "s/it" not in line and not line.startswith(("collect ", "Epoch ", "rollout"))]


@pytest.mark.parametrize("signum, code, said", [(signal.SIGINT, 130, "udit collect: interrupted by Ctrl+C"),
                                                (signal.SIGTERM, 143, "udit collect: stopped by SIGTERM")])
def test_collect_with_workers_stops_in_one_line_and_writes_nothing(signum: int, code: int, said: str,
                                                                   tmp_path: Path) -> None:
    out = tmp_path / "demos.hdf5"
    udit = Udit("collect", "--task", "Lift", "--n_episodes", "40", "--n_workers", "2", "--out", str(out), cwd=tmp_path)
    udit.wait_for_count(2, 40, timeout=60)  # both workers are running episodes
    # Ctrl+C reaches the whole group, workers included; a SIGTERM (kill, a scheduler) the parent alone.
    (udit.signal_group if signum == signal.SIGINT else udit.signal)(signum)
    ended, lines = udit.end()
    assert ended == code and udit_lines(lines) == [said], lines
    assert not any(t in udit.text for t in TRACEBACKS)
    assert list(tmp_path.iterdir()) == []  # no demos.hdf5, no temporary file beside it


@pytest.mark.slow
def test_ctrl_c_in_a_fit_saves_last_ckpt_keeps_the_run_and_exits_130_and_eval_stops_in_one_line(
        lift_hdf5: Path, tmp_path: Path) -> None:
    # Rollouts at every epoch, in two workers: most of the fit is spent in them, where SIGINT had
    # ended it with exit 1 before its first checkpoint and deleted the run folder.
    udit = Udit("fit", "--data.path", str(lift_hdf5), "--model.width", "16", "--model.head_dim", "8",
                "--data.batch_size", "32", "--trainer.max_steps", "100000", "--trainer.default_root_dir", "runs",
                "--rollout.every_n_epochs", "1", "--rollout.n_episodes", "20", "--rollout.n_workers", "2",
                "--rollout.max_steps", "100", "--rollout.n_videos", "0", "--data.num_workers", "1", cwd=tmp_path)
    udit.wait_for("rollout at step", timeout=240)
    udit.wait_for_processes(4, timeout=120)  # the fit, its DataLoader worker and two rollout workers
    time.sleep(2)
    udit.signal_group(signal.SIGINT)
    code, lines = udit.end()
    assert code == 130, lines
    assert not any(t in udit.text for t in TRACEBACKS), udit.text[-3000:]
    last = tmp_path / "runs" / "version_0" / "checkpoints" / "last.ckpt"
    saved = [line for line in lines if line.startswith("Ctrl+C (SIGINT) at step")]
    assert len(saved) == 1 and saved[0].endswith(f"saved {last}; the same command with --ckpt_path last continues "
                                                 "the run"), lines
    assert "Received SIGTERM" not in udit.text  # Lightning's word for the stop, not the user's
    step = int(saved[0].split()[4].rstrip(":"))
    assert torch.load(last, map_location="cpu", weights_only=True)["global_step"] == step > 0

    udit = Udit("eval", "--ckpt_path", str(last), "--n_episodes", "40", "--n_workers", "2", "--max_steps", "100",
                cwd=tmp_path)
    udit.wait_for_processes(3, timeout=120)  # udit eval and its two workers
    time.sleep(3)
    udit.signal_group(signal.SIGINT)
    code, lines = udit.end()
    assert code == 130 and udit_lines(lines)[-1] == "udit eval: interrupted by Ctrl+C", lines
    assert not any(t in udit.text for t in TRACEBACKS), udit.text[-3000:]
