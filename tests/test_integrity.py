"""What udit loads is what it says it loaded, and what it refuses it leaves as it was: the sha256 of
every file a policy is loaded from is printed and recorded; a user's HDF5 file is self-contained and
its declared shapes are backed by stored data, or it is refused in one line, byte for byte unchanged."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from test_export import POLICIES, fitted, save
from udit.errors import UditError


def test_udit_eval_prints_and_records_the_sha256_of_what_it_loaded(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture) -> None:
    from udit.evaluation import EvalSpec, evaluate_checkpoint
    from udit.policy import DiffusionPolicy
    from udit.serve.export import export_checkpoint
    from udit.sim.env import default_env_args

    policy = fitted(DiffusionPolicy(obs_shapes={"object": [10], "robot0_eef_pos": [3]}, width=16, head_dim=8,
                                    env_args=default_env_args("Lift")))
    ckpt = save(policy, tmp_path / "p.ckpt")
    folder = export_checkpoint(ckpt, tmp_path / "exported")
    for source, files in ((ckpt, [ckpt]), (folder, [folder / n for n in ("config.json", "model.safetensors",
                                                                        "normalizer.safetensors")])):
        digests = {str(f): hashlib.sha256(f.read_bytes()).hexdigest() for f in files}
        out = tmp_path / f"{source.name}.json"
        capsys.readouterr()
        evaluate_checkpoint(str(source), EvalSpec(n_episodes=1, max_steps=2, out=str(out)))
        printed = capsys.readouterr().out.splitlines()
        assert printed[0] == "loaded " + ", ".join(f"{f} (sha256 {d})" for f, d in digests.items())
        assert json.loads(out.read_text())["sha256"] == digests
