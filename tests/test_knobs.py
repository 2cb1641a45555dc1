"""No silent knobs: a knob either changes the network that is built, or it is refused in one line.

An ablation that did not happen is the worst defect a tool for ablations can have, so every shared
knob is tested on every backbone that takes it, and refused on every backbone that does not.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from udit import registry
from udit.errors import UditError
from udit.policy import ACTPolicy, DiffusionPolicy

OBS = {"object": [10], "robot0_eef_pos": [3]}
# A value away from the default for every knob shared by backbones.
OTHER = {"width": 32, "depth": [2, 1, 1], "head_dim": 16, "mlp_ratio": 2.0, "dropout": 0.2, "block": "cross_attn",
         "mask": "causal", "decoder": "symmetric"}
DEFAULTS = {k: p.default for k, p in inspect.signature(DiffusionPolicy.__init__).parameters.items() if k in OTHER}
BACKBONES = ["udit", "dit", "unet", "transformer"]


def build(**kwargs) -> torch.nn.Module:
    torch.manual_seed(0)
    return DiffusionPolicy(obs_shapes=OBS, horizon=16, **kwargs).noise_net


def differs(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    """Whether two noise networks differ in structure or, given the same random weights, in output
    (in training mode, so dropout counts, and with the same dropout draws)."""
    shapes = lambda m: {k: tuple(v.shape) for k, v in m.state_dict().items()}  # noqa: E731
    if shapes(a) != shapes(b):
        return True
    torch.manual_seed(1)
    state = {k: torch.randn_like(v) if v.is_floating_point() else v for k, v in a.state_dict().items()}
    a.load_state_dict(state)
    b.load_state_dict(state)
    x, t, c = torch.randn(2, 16, 7), torch.tensor([3, 40]), torch.randn(2, 2, 64)
    outputs = []
    for net in (a.train(), b.train()):
        torch.manual_seed(2)
        outputs.append(net(x, t, c))
    return not torch.allclose(*outputs)


def takes(backbone: str) -> set[str]:
    return set(registry.parameters("backbone", backbone)) & set(OTHER)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_every_shared_knob_a_backbone_takes_changes_its_network(backbone: str) -> None:
    assert takes(backbone), backbone
    base = build(backbone=backbone)
    for knob in sorted(takes(backbone)):
        assert differs(base, build(backbone=backbone, **{knob: OTHER[knob]})), f"{backbone}: --model.{knob} did nothing"
        base = build(backbone=backbone)  # differs() loaded random weights into it


@pytest.mark.parametrize("backbone", BACKBONES)
def test_every_shared_knob_a_backbone_lacks_is_refused_away_from_its_default(backbone: str) -> None:
    for knob in sorted(set(OTHER) - takes(backbone)):
        with pytest.raises(UditError, match=rf"`{knob}`=.* does not apply to backbone '{backbone}'"):
            build(backbone=backbone, **{knob: OTHER[knob]})
        build(backbone=backbone, **{knob: DEFAULTS[knob]})  # at its default it is simply not used


def test_the_paper_ablations_each_change_the_udit_network() -> None:
    base = build()
    for flag, value in [("block", "cross_attn"), ("block", "film"), ("mask", "causal"), ("decoder", "symmetric")]:
        assert differs(base, build(**{flag: value})), flag
        base = build()


def test_a_checkpoint_records_what_was_built() -> None:
    policy = DiffusionPolicy(obs_shapes=OBS, backbone="dit", block="film", depth=[3])
    assert (policy.hparams.backbone, policy.hparams.block, policy.hparams.depth) == ("dit", "film", [3])
    blocks = [type(m).__name__ for m in policy.noise_net.modules() if type(m).__name__.endswith("Block")]
    assert blocks == ["FiLMBlock"] * 3


def test_encoder_knobs_are_checked_the_same_way() -> None:
    with pytest.raises(UditError, match=r"`obs_feature_dim`=32 does not apply to obs_encoder 'identity'"):
        DiffusionPolicy(obs_shapes=OBS, obs_encoder="identity", obs_feature_dim=32)
    assert DiffusionPolicy(obs_shapes=OBS, obs_feature_dim=32).obs_encoder.output_dim == 32
    with pytest.raises(UditError, match=r"`obs_encoder_kwargs`: obs_encoder 'mlp' takes no option\(s\) crop"):
        DiffusionPolicy(obs_shapes=OBS, obs_encoder_kwargs={"crop": 76})
    hidden = DiffusionPolicy(obs_shapes=OBS, obs_encoder_kwargs={"hidden_dim": 8}).obs_encoder.net[0]
    assert hidden.out_features == 8


def test_backbone_options_are_checked() -> None:
    with pytest.raises(UditError, match=r"backbone 'unet' takes no option\(s\) width \(set `width` instead\)"):
        build(backbone="unet", backbone_kwargs={"width": 8})
    with pytest.raises(UditError, match=r"backbone 'udit' takes no option\(s\) kernel_size; its own options: none"):
        build(backbone_kwargs={"kernel_size": 3})
    assert differs(build(backbone="unet"), build(backbone="unet", backbone_kwargs={"kernel_size": 3}))


def test_act_refuses_n_action_steps_it_would_ignore() -> None:
    with pytest.raises(UditError, match=r"`n_action_steps`=8 does not apply with `temporal_ensemble`"):
        ACTPolicy(obs_shapes=OBS, temporal_ensemble=0.01)
    ACTPolicy(obs_shapes=OBS, temporal_ensemble=0.01, n_action_steps=1)


@pytest.mark.parametrize("flags, message", [
    (["--model.backbone=unet", "--model.block=film"], "--model.block='film' does not apply to backbone 'unet'"),
    (["--model.backbone=dit", "--model.decoder=symmetric"],
     "--model.decoder='symmetric' does not apply to backbone 'dit'"),
    (["--model.backbone=transformer", "--model.mask=causal"],
     "--model.mask='causal' does not apply to backbone 'transformer'"),
    (["--model.backbone=unet", "--model.head_dim=16"], "--model.head_dim=16 does not apply to backbone 'unet'"),
])
def test_fit_refuses_a_silent_knob_in_one_line_before_reading_data(flags: list[str], message: str,
                                                                   tmp_path: Path, udit_here: Callable) -> None:
    """With no dataset on disk: the refusal comes before the default scripted demos would be collected."""
    done = udit_here("fit", *flags, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"udit: error: {message}, which takes no "
                                                f"{flags[1].split('=')[0].split('.')[-1]}; leave it at its default "
                                                f"{DEFAULTS[flags[1].split('=')[0].split('.')[-1]]!r}"]
    assert list(tmp_path.iterdir()) == []  # no data collected, no run directory


@pytest.mark.parametrize("flags, message", [
    # Before the class switch, jsonargparse would drop it without a word.
    (["--model.block=cross_attn", "--model", "ACTPolicy"],
     "--model.block does not apply to ACTPolicy, which takes no block"),
    (["--model", "ACTPolicy", "--model.num_inference_steps", "10"],
     "--model.num_inference_steps does not apply to ACTPolicy, which takes no num_inference_steps"),
    (["--config", "configs/cpu/act.yaml", "--model.backbone_kwargs.kernel_size", "3"],
     "--model.backbone_kwargs does not apply to ACTPolicy, which takes no backbone_kwargs"),
])
def test_switching_policy_class_refuses_the_arguments_it_would_drop(flags: list[str], message: str,
                                                                    udit_here: Callable) -> None:
    root = Path(__file__).resolve().parents[1]
    done = udit_here("fit", *flags, "--print_config", cwd=root)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [f"udit: error: {message}"]


def test_the_act_config_keeps_the_diffusion_knobs_of_its_base_at_their_defaults(udit_here: Callable) -> None:
    """configs/cpu/act.yaml inherits block, sampler, ... from configs/udit.yaml: at their defaults, so not refused."""
    root = Path(__file__).resolve().parents[1]
    args = ["fit", "--config", "configs/cpu/act.yaml", "--print_config"]
    done = udit_here(*args, cwd=root)
    assert done.returncode == 0, done.stderr
    assert "class_path: udit.ACTPolicy" in done.stdout and "block:" not in done.stdout


def test_the_library_names_an_argument_and_the_command_line_spells_its_flag() -> None:
    """One place makes the flag: a policy built in Python is told of its argument, ``udit fit`` of the flag."""
    from udit.errors import ArgumentError

    with pytest.raises(ArgumentError) as refused:
        DiffusionPolicy(obs_shapes=OBS, sampler="euler", num_inference_steps=0)
    assert str(refused.value).startswith("`sampler`=euler does not apply to `objective`=epsilon: ")
    flags = str(refused.value.as_flags())
    assert flags.startswith("--model.sampler=euler does not apply to --model.objective=epsilon: ")
