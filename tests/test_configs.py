"""Composed configs: one base, small deltas that name it, and nothing a delta repeats."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from udit.errors import UditError
from udit.training.cli import UditCLI, expand_configs

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
DELTAS = sorted(p for p in CONFIGS.rglob("*.yaml") if p != CONFIGS / "udit.yaml")


def merged(path: Path) -> dict[str, Any]:
    """A config's YAML with its bases merged under it, key by key."""
    content = yaml.safe_load(path.read_text())
    bases = content.pop("base", [])
    out: dict[str, Any] = {}
    for base in [bases] if isinstance(bases, str) else bases:
        out = merge(out, merged(path.parent / base))
    return merge(out, content)


def merge(a: dict, b: dict) -> dict:
    return {**a, **{k: merge(a[k], v) if isinstance(v, dict) and isinstance(a.get(k), dict) else v
                    for k, v in b.items()}}


def leaves(tree: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in tree.items():
        out.update(leaves(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


@pytest.mark.parametrize("path", DELTAS, ids=lambda p: str(p.relative_to(CONFIGS)))
def test_every_config_is_a_delta_that_changes_everything_it_sets(path: Path) -> None:
    content = yaml.safe_load(path.read_text())
    assert "base" in content, f"{path} names no base config"
    bases = content.pop("base")
    base: dict[str, Any] = {}
    for b in [bases] if isinstance(bases, str) else bases:
        base = merge(base, merged(path.parent / b))
    inherited = leaves(base)
    repeated = {k: v for k, v in leaves(content).items() if k in inherited and inherited[k] == v}
    assert not repeated, f"{path} repeats what its base sets: {repeated}"


def test_the_cpu_udit_config_is_the_default_run_in_its_own_folder(lift_hdf5: Path) -> None:
    def config(*args: str) -> dict:
        # --data.path after the config, which sets data.path: null (given before, the config undid it,
        # and instantiating the datamodule collected the 100 scripted demos into data/: a minute).
        cli = UditCLI([*args, "--data.path", str(lift_hdf5)], run=False)
        return {k: v for k, v in leaves(cli.config.as_dict()).items() if not k.startswith("config")}

    default, cpu = config("--config", str(CONFIGS / "udit.yaml")), config("--config", str(CONFIGS / "cpu/udit.yaml"))
    assert {k for k in default if default[k] != cpu[k]} == {"trainer.default_root_dir"}
    assert cpu["trainer.default_root_dir"] == "runs/cpu_udit"


def test_bases_are_expanded_in_order_relative_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "base.yaml").write_text("model:\n  width: 8\n")
    (tmp_path / "a" / "mid.yaml").write_text("base: ../base.yaml\nmodel:\n  depth: [2, 2]\n")
    (tmp_path / "a" / "top.yaml").write_text("base: [mid.yaml]\ntrainer:\n  max_steps: 3\n")
    args = expand_configs(["fit", "--config", str(tmp_path / "a" / "top.yaml"), "--model.width", "4"])
    assert args[:3] == ["fit", "--config", str(tmp_path / "a" / "../base.yaml")]
    assert [yaml.safe_load(a) for a in args[4:7:2]] == [{"model": {"depth": [2, 2]}}, {"trainer": {"max_steps": 3}}]
    assert args[-2:] == ["--model.width", "4"]


def test_a_config_that_is_its_own_base_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "loop.yaml").write_text("base: loop.yaml\n")
    with pytest.raises(UditError, match="its base configs include itself"):
        expand_configs(["--config", str(tmp_path / "loop.yaml")])
    (tmp_path / "bad.yaml").write_text("base: {a: 1}\n")
    with pytest.raises(UditError, match="'base' must be a config path or a list of them"):
        expand_configs(["--config", str(tmp_path / "bad.yaml")])
