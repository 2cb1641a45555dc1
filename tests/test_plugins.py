"""A component from outside the package registers through the ``udit.components`` entry-point group,
exactly as udit's own components do, and is then a CLI choice and a buildable block."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PLUGIN = '''
"""A gated block: AdaLN-Zero with a learned scalar gate on the attention branch."""
import torch
from torch import nn

from udit.nn.blocks import AdaLNBlock
from udit.registry import register


@register("block", "gated")
class GatedBlock(AdaLNBlock):
    cond_tokens = False

    def __init__(self, width: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0) -> None:
        super().__init__(width, heads, mlp_ratio, dropout)
        self.gate = nn.Parameter(torch.ones(1))

    def zero_init(self) -> None:
        super().zero_init()
        nn.init.zeros_(self.gate)
'''

BUILD = '''
import json
from udit import registry
from udit.policy import DiffusionPolicy

policy = DiffusionPolicy(obs_shapes={"object": [10]}, block="gated", depth=[1, 2])
blocks = [type(m).__name__ for m in policy.noise_net.modules() if type(m).__name__.endswith("Block")]
gates = [float(m.gate) for m in policy.noise_net.modules() if hasattr(m, "gate")]
print(json.dumps({"blocks": registry.names("block"), "built": blocks, "gates": gates}))
'''


@pytest.fixture()
def plugin_path(tmp_path: Path) -> Path:
    """A plugin module and the installed-distribution metadata that names it in the entry-point group."""
    tmp_path = tmp_path / "plugin"
    tmp_path.mkdir()
    (tmp_path / "udit_gated.py").write_text(textwrap.dedent(PLUGIN))
    info = tmp_path / "udit_gated-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: udit-gated\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[udit.components]\ngated = udit_gated\n")
    return tmp_path


def run(args: list[str], plugin_path: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_a_block_from_outside_the_package_is_built_through_the_entry_point(plugin_path: Path, tmp_path: Path) -> None:
    done = run(["-c", BUILD], plugin_path, tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["blocks"] == ["adaln", "cross_attn", "film", "gated"]
    assert result["built"] == ["GatedBlock"] * 4  # encoder stages of 1 and 2 blocks, a decoder stage of 1
    assert result["gates"] == [0.0] * 4  # the backbone ran the block's zero_init


@pytest.mark.slow
def test_the_plugin_block_is_a_cli_choice(plugin_path: Path, lift_hdf5: Path, tmp_path: Path) -> None:
    done = run(["-m", "udit.cli", "params", "--model.block=gated", "--data.path", str(lift_hdf5), "--json"],
               plugin_path, tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1])["params"]["noise_net"] > 0
    elsewhere = tmp_path / "elsewhere"  # not the plugin's folder, which python -m would put on sys.path
    elsewhere.mkdir()
    without = subprocess.run([sys.executable, "-m", "udit.cli", "params", "--model.block=gated"], cwd=elsewhere,
                             capture_output=True, text=True, timeout=300)
    assert without.returncode == 2
    assert "is not a registered block; choose from adaln, cross_attn, film" in without.stderr
