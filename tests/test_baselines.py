"""The paper's baselines as registered backbones: reference parameter counts and defining behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from udit import registry
from udit.nn.transformer import TransformerForDiffusion
from udit.nn.unet import ConditionalUNet1D, FiLMResidualBlock

# Diffusion Policy's noise networks at its Lift low-dim settings (references.md; the DP-T count is the
# reference's layer arithmetic: 8 pre-norm decoder layers of width 256 plus stems and head).
DP_UNET_LIFT_LOWDIM = 65.8e6
DP_TRANSFORMER_LIFT_LOWDIM = 8_965_895


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def reference_unet() -> ConditionalUNet1D:
    return ConditionalUNet1D(7, 16, 19, 2, width=256, depth=[2, 2, 2], step_dim=256, kernel_size=5, n_groups=8)


def reference_transformer() -> TransformerForDiffusion:
    return TransformerForDiffusion(7, 10, 19, 2, width=256, depth=[8], head_dim=64, dropout=0.3, p_drop_emb=0.0)


def test_unet_has_the_reference_parameter_count() -> None:
    assert abs(n_params(reference_unet()) - DP_UNET_LIFT_LOWDIM) / DP_UNET_LIFT_LOWDIM < 0.005


def test_transformer_has_the_reference_parameter_count() -> None:
    count = n_params(reference_transformer())
    assert abs(count - DP_TRANSFORMER_LIFT_LOWDIM) / DP_TRANSFORMER_LIFT_LOWDIM < 0.005


def test_unet_film_reaches_every_residual_block() -> None:
    """Changing only the observation changes the output of every residual block (scale and bias)."""
    torch.manual_seed(0)
    net = ConditionalUNet1D(7, 16, 5, 2, width=16, depth=[2, 2, 2], n_groups=4).eval()
    blocks = [m for m in net.modules() if isinstance(m, FiLMResidualBlock)]
    assert len(blocks) == 3 * 2 + 2 + 2 * 2  # two per down level, two in the middle, two per up level
    outputs: dict[int, list[torch.Tensor]] = {i: [] for i in range(len(blocks))}
    for i, block in enumerate(blocks):
        block.register_forward_hook(lambda _m, _in, out, i=i: outputs[i].append(out))
    sample, t = torch.randn(2, 16, 7), torch.tensor([3, 50])
    net(sample, t, torch.zeros(2, 2, 5))
    net(sample, t, torch.ones(2, 2, 5))
    for i, (a, b) in outputs.items():
        # The first block sees the same input both times, so any change there comes from FiLM alone.
        assert not torch.allclose(a, b), f"residual block {i} ignores the condition"
    film = blocks[0].film[1]
    assert film.out_features == 2 * blocks[0].conv1[0].out_channels  # a scale and a bias per channel


def test_transformer_self_attention_is_causal() -> None:
    torch.manual_seed(0)
    net = TransformerForDiffusion(7, 10, 5, 2, width=32, depth=[2], head_dim=16, dropout=0.0).eval()
    sample, t, cond = torch.randn(1, 10, 7), torch.tensor([10]), torch.randn(1, 2, 5)
    changed = sample.clone()
    changed[:, 6] += 1.0
    a, b = net(sample, t, cond), net(changed, t, cond)
    assert torch.allclose(a[:, :6], b[:, :6], atol=1e-6)  # earlier actions cannot see step 6
    assert not torch.allclose(a[:, 6:], b[:, 6:])


def test_transformer_memory_mask_hides_later_observations_from_the_first_action() -> None:
    """Action t reads the step token and observations up to t + 1 (mask t >= s - 1)."""
    torch.manual_seed(0)
    net = TransformerForDiffusion(7, 10, 5, 3, width=32, depth=[2], head_dim=16, dropout=0.0).eval()
    sample, t, cond = torch.randn(1, 10, 7), torch.tensor([10]), torch.randn(1, 3, 5)
    changed = cond.clone()
    changed[:, 2] += 1.0  # the third observation: condition token s = 3
    a, b = net(sample, t, cond), net(sample, t, changed)
    assert torch.allclose(a[:, :2], b[:, :2], atol=1e-6)  # actions 0 and 1 may read obs tokens up to 1 and 2
    assert not torch.allclose(a[:, 2:], b[:, 2:])


def test_transformer_decays_only_linear_and_attention_weights() -> None:
    net = reference_transformer()
    decay, no_decay = net.optim_groups(1e-3)
    assert decay["weight_decay"] == 1e-3 and no_decay["weight_decay"] == 0.0
    names = {id(p): n for n, p in net.named_parameters()}
    assert all(names[id(p)].endswith("weight") and "norm" not in names[id(p)] for p in decay["params"])
    no_decay_names = {names[id(p)] for p in no_decay["params"]}
    assert {"position", "cond_position"} <= no_decay_names
    assert all(n.endswith("bias") or "norm" in n or "position" in n for n in no_decay_names)
    assert len(decay["params"]) + len(no_decay["params"]) == len(list(net.parameters()))


@pytest.mark.parametrize("block", ["adaln", "cross_attn", "film"])
def test_dit_outputs_zero_at_initialisation(block: str) -> None:
    net = registry.build("backbone", "dit", action_dim=7, horizon=16, cond_dim=12, n_obs_steps=2, width=32,
                         depth=[2], head_dim=16, block=block)
    out = net(torch.randn(3, 16, 7), torch.tensor([1, 2, 3]), torch.randn(3, 2, 12))
    assert out.shape == (3, 16, 7) and torch.count_nonzero(out) == 0


def test_dit_reuses_the_udit_block_and_is_bidirectional() -> None:
    from udit.nn.blocks import AdaLNBlock

    torch.manual_seed(0)
    net = registry.build("backbone", "dit", action_dim=7, horizon=16, cond_dim=12, n_obs_steps=2, width=32,
                         depth=[2], head_dim=16)
    assert all(isinstance(b, AdaLNBlock) for b in net.stage.blocks)
    for p in net.parameters():  # leave the zero initialisation, so the output depends on the input
        torch.nn.init.normal_(p, std=0.1)
    sample, t, cond = torch.randn(1, 16, 7), torch.tensor([5]), torch.randn(1, 2, 12)
    changed = sample.clone()
    changed[:, 15] += 1.0
    assert not torch.allclose(net(sample, t, cond)[:, 0], net(changed, t, cond)[:, 0])


@pytest.mark.parametrize("backbone", ["udit", "unet", "transformer", "dit"])
def test_backbones_take_the_shared_size_knobs(backbone: str) -> None:
    """One config serves every backbone: a shared knob it lacks is refused unless at its default."""
    from udit.errors import UditError
    from udit.registry import Knob

    given = dict(action_dim=7, horizon=16, cond_dim=19, n_obs_steps=2)
    knobs = {"width": Knob(32, 64, "width"), "depth": Knob([2, 2], [1, 1, 1], "depth"),
             "mask": Knob("bidirectional", "bidirectional", "mask")}
    if backbone != "unet":  # heads that divide the width (unet has no attention, and refuses the knob)
        knobs["head_dim"] = Knob(16, 32, "head_dim")
    registry.check_with("backbone", backbone, set(given), knobs, {}, own_argument="backbone_kwargs")
    net = registry.build_with("backbone", backbone, given, knobs, own={})
    assert net(torch.randn(2, 16, 7), torch.tensor([1, 2]), torch.randn(2, 2, 19)).shape == (2, 16, 7)
    with pytest.raises(UditError, match="^`backbone_kwargs`: backbone '.*' takes no option"):
        registry.check_with("backbone", backbone, set(given), knobs, {"nonsense": 1}, own_argument="backbone_kwargs")


PAPER_CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "paper"


@pytest.mark.slow
@pytest.mark.parametrize("name, size", [("udit", 93e6), ("dit", 93e6), ("dp_unet_93m", 93e6), ("dp_unet", 255.6e6)])
def test_paper_configs_have_the_papers_noise_network_sizes(name: str, size: float, camera_hdf5: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    """U-DiT, DiT and the real-robot DP-U at ~93M; the simulation DP-U at Diffusion Policy's 255.6M."""
    from udit.cli import main

    main(["params", "--config", str(PAPER_CONFIGS / f"{name}.yaml"), "--data.path", str(camera_hdf5), "--json"])
    count = json.loads(capsys.readouterr().out)["params"]["noise_net"]
    assert abs(count - size) / size <= 0.03, f"{name}: {count:,}"


@pytest.mark.slow
def test_paper_act_config_builds_the_act_policy(camera_hdf5: Path) -> None:
    from udit.policy import ACTPolicy
    from udit.training.cli import UditCLI

    cli = UditCLI(["--config", str(PAPER_CONFIGS / "act.yaml"), "--data.path", str(camera_hdf5),
                   "--trainer.precision", "32"], run=False)
    assert isinstance(cli.model, ACTPolicy) and cli.model.hparams.temporal_ensemble == 0.01
    assert cli.model.hparams.obs_encoder == "resnet18" and len(cli.model.obs_encoder.cameras) == 2


@pytest.mark.parametrize("name", ["udit", "dit", "dp_unet", "dp_unet_93m", "dp_transformer", "act"])
def test_paper_configs_train_on_every_step_of_a_short_scripted_demo(name: str) -> None:
    """At the paper's 32-step chunk, Diffusion Policy's padding would make only 11 of a 34-step scripted
    Lift demo's steps a window's present (4 for ACT, which executes one step at a time); the CPU study's
    horizon-32 runs failed on it. The GPU grids' configs cover every step."""
    from udit.chunking import ChunkGeometry
    from udit.training.cli import UditCLI

    config = UditCLI(["--config", str(PAPER_CONFIGS / f"{name}.yaml")], run=False, instantiate=False).config
    model, data = config.model.init_args, config.data
    geometry = ChunkGeometry(model.horizon, model.n_obs_steps, model.n_action_steps)
    presents = [start + geometry.now for start in geometry.window_starts(34, data.pad_after)]
    assert model.horizon == 32 and presents == list(range(34))
    assert len(geometry.window_starts(34, "action_steps")) <= 11


CPU_CONFIGS = PAPER_CONFIGS.parent / "cpu"


def test_cpu_configs_match_udit_within_two_percent(lift_hdf5: Path, capsys: pytest.CaptureFixture) -> None:
    from udit.cli import main

    counts = {}
    for name in ["udit", "dit", "dp_unet", "dp_transformer", "act"]:
        main(["params", "--config", str(CPU_CONFIGS / f"{name}.yaml"), "--data.path", str(lift_hdf5), "--json"])
        params = json.loads(capsys.readouterr().out)["params"]
        counts[name] = params.get("noise_net", params.get("transformer"))
    assert all(abs(count / counts["udit"] - 1) <= 0.02 for count in counts.values()), counts


def test_unet_depth_sets_residual_blocks_per_level_down_and_up() -> None:
    net = ConditionalUNet1D(7, 16, 5, 2, width=16, depth=[3, 1, 2], n_groups=4)
    assert [len(blocks) for blocks, _ in net.down] == [3, 1, 2]
    assert [len(blocks) for blocks, _ in net.up] == [1, 3]  # the up path mirrors levels 1 and 0
    assert net(torch.randn(2, 16, 7), torch.tensor([1, 2]), torch.randn(2, 2, 5)).shape == (2, 16, 7)
