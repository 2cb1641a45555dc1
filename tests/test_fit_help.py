"""``udit fit --help`` is the run's own flags, first and short: every model and data flag with its
default and, for a component, its registered choices, read from the source before torch loads, and
each one what the parser itself takes; Lightning's whole Trainer documentation is behind --help_full."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from udit import registry
from udit.training.cli import MODEL_CHOICES, TRAINER_DEFAULTS, UditCLI
from udit.training.flags import SECTIONS, cli_defaults, fit_help, registered, section_flags


@pytest.fixture(scope="module")
def parsed() -> dict:
    return UditCLI([], run=False, instantiate=False).config.as_dict()


def plain(value: object) -> object:
    return json.loads(json.dumps(value))  # tuples as lists, as the parsed config holds them


def test_every_flag_has_the_parsers_default(parsed: dict) -> None:
    choices = registered()
    for section in SECTIONS:
        flags = section_flags(section, choices)
        assert flags, section
        for flag in flags:
            key = flag.name.removeprefix(f"--{section}.")
            values = parsed["model"]["init_args"] if section == "model" else parsed[section]
            assert key in values, flag.name
            assert plain(flag.default) == plain(values[key]), flag.name
    trainer, checkpoint, wandb = cli_defaults()
    assert trainer == TRAINER_DEFAULTS and all(parsed["trainer"][k] == v for k, v in trainer.items())
    assert all(parsed["checkpoint"][k.removeprefix("checkpoint.")] == v for k, v in checkpoint.items())
    assert {f.name: f.default for f in wandb} == {f"--wandb.{k}": v for k, v in parsed["wandb"].items()}


def test_a_components_flag_lists_exactly_the_registered_choices() -> None:
    model = {f.name: f for f in section_flags("model", registered())}
    for key, kind in MODEL_CHOICES.items():
        assert model[f"--model.{key}"].kind == "{" + ",".join(registry.names(kind)) + "}", key


def test_the_help_shows_the_models_flags_first_and_the_trainers_documentation_behind_a_flag(
        tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("fit", "--help", cwd=tmp_path)
    assert done.returncode == 0 and done.stdout == fit_help("fit")
    lines = done.stdout.splitlines()
    assert len(lines) < 200 and lines[0].startswith("usage: udit fit")
    block = next(i for i, line in enumerate(lines) if line.startswith("  --model.block "))
    assert block < 15 and lines[block] == "  --model.block {adaln,cross_attn,film}  (default: adaln)"
    assert "  --data.demo_task {Lift,PickPlaceCan,NutAssemblySquare,Stack,Door}  (default: Lift)" in lines
    assert udit_here("validate", "-h", cwd=tmp_path).stdout.startswith("usage: udit validate")
    full = udit_here("fit", "--help_full", cwd=tmp_path)
    assert full.returncode == 0 and len(full.stdout.splitlines()) > 400 and "--trainer.gradient_clip_algorithm" in (
        full.stdout)
    assert list(tmp_path.iterdir()) == []
