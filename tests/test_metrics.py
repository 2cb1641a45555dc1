"""Metrics on torchmetrics: the rollout record udit wrote before them, byte for byte."""

from __future__ import annotations

import json
import re
import time
import types
from pathlib import Path

import pytest
from test_cli import tiny

from udit.cli import main
from udit.training.cli import UditCLI

REFERENCE = Path(__file__).parent / "data" / "metrics"


def stopped_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every duration the rollout path measures is 0, so its records are the same bytes on every run."""
    clock = types.SimpleNamespace(**{k: getattr(time, k) for k in dir(time) if not k.startswith("_")})
    clock.perf_counter = lambda: 0.0
    import udit.sim.episode
    import udit.sim.rollouts
    import udit.training.callback

    for module in (udit.sim.episode, udit.sim.rollouts, udit.training.callback):
        monkeypatch.setattr(module, "time", clock)


def without_file_identity(text: str, tmp_path: Path) -> str:
    """A result file without what names its checkpoint file (path, size, time, hashes): not the rollouts'."""
    text = text.replace(str(tmp_path), "<tmp>")
    text = re.sub(r'"(size|mtime_ns)": \d+', r'"\1": 0', text)
    return re.sub(r'"[0-9a-f]{64}"', '"<sha256>"', text)


@pytest.mark.slow
def test_rollout_records_are_the_bytes_udit_wrote_before_torchmetrics(lift_hdf5: Path, tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """rollouts.jsonl and ``udit eval --out`` of a seeded run equal the files the code before the
    torchmetrics aggregations wrote (tests/data/metrics: this test's files at commit 95a4262)."""
    stopped_clock(monkeypatch)
    runs = tmp_path / "runs"
    UditCLI(tiny(lift_hdf5, runs, "--trainer.max_steps", "4", "--rollout.n_episodes", "3", "--rollout.max_steps",
                 "12", "--rollout.n_videos", "0", "--wandb.mode", "disabled", "--trainer.accelerator", "cpu"))
    out = tmp_path / "eval.json"
    main(["eval", "--ckpt_path", str(runs / "version_0" / "checkpoints" / "last.ckpt"), "--n_episodes", "2",
          "--max_steps", "12", "--out", str(out)])
    written = {"rollouts.jsonl": (runs / "version_0" / "rollouts.jsonl").read_text(),
               "eval.json": without_file_identity(out.read_text(), tmp_path)}
    for name, text in written.items():
        assert text == (REFERENCE / name).read_text(), name
    assert [e["seed"] for e in json.loads(written["rollouts.jsonl"])["episodes"]] == [100000, 100001, 100002]
