"""The paper's U-DiT structure, shown by behaviour: stages, widths, masks, decoder, zero init."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from udit import registry

W, H, DA, DC, TO = 16, 32, 7, 12, 2


def build(**kwargs) -> nn.Module:
    args = dict(action_dim=DA, horizon=H, cond_dim=DC, n_obs_steps=TO, width=W, depth=[1, 1, 1], head_dim=8)
    return registry.build("backbone", "udit", **{**args, **kwargs})


def randomise(model: nn.Module) -> nn.Module:
    """Undo the zero initialisation, so every path carries signal."""
    torch.manual_seed(0)
    for p in model.parameters():
        nn.init.normal_(p, std=0.2)
    return model


def inputs(batch: int = 2):
    torch.manual_seed(1)
    return torch.randn(batch, H, DA), torch.randint(0, 100, (batch,)), torch.randn(batch, TO, DC)


@pytest.mark.parametrize("block", ["adaln", "cross_attn", "film"])
def test_bidirectional_first_step_sees_last_input(block: str) -> None:
    model = randomise(build(block=block, mask="bidirectional")).eval()
    x, t, c = inputs()
    x2 = x.clone()
    x2[:, -1] += 1.0
    assert not torch.allclose(model(x, t, c)[:, 0], model(x2, t, c)[:, 0], atol=1e-5)


def leaks(model: nn.Module, horizon: int) -> list[tuple[int, int]]:
    """Every (input step t, output step s < t) where perturbing input t changes output s."""
    torch.manual_seed(1)
    x, timestep, c = torch.randn(2, horizon, DA), torch.randint(0, 100, (2,)), torch.randn(2, TO, DC)
    with torch.no_grad():
        y = model(x, timestep, c)
        found = []
        for t in range(horizon):
            x2 = x.clone()
            x2[:, t] += 1.0
            changed = (model(x2, timestep, c) - y).abs().amax(dim=(0, 2)) > 1e-6
            found += [(t, s) for s in range(t) if changed[s]]
            assert changed[t], f"output step {t} ignores its own input"  # the test can see a change
    return found


def causal_net(backbone: str, horizon: int, block: str, mask: str = "causal") -> nn.Module:
    args = dict(action_dim=DA, horizon=horizon, cond_dim=DC, n_obs_steps=TO, width=W, head_dim=8, block=block,
                mask=mask, depth=[1, 1, 1] if backbone == "udit" else [2])
    return randomise(registry.build("backbone", backbone, **args)).eval()


@pytest.mark.parametrize("backbone", ["udit", "dit"])
@pytest.mark.parametrize("horizon", [16, 32])
@pytest.mark.parametrize("block", ["adaln", "cross_attn", "film"])
def test_causal_mask_no_output_step_depends_on_a_later_input(backbone: str, horizon: int, block: str) -> None:
    """The causal ablation is causal end to end, through U-DiT's down- and upsampling too."""
    assert leaks(causal_net(backbone, horizon, block), horizon) == []


def test_the_causality_test_catches_a_leak(monkeypatch: pytest.MonkeyPatch) -> None:
    """A mask that lets each step see the next one, and a bidirectional U-DiT, both fail it."""
    def leaky(length: int, device: torch.device | None = None) -> torch.Tensor:
        return torch.ones(length, length, dtype=torch.bool, device=device).tril(diagonal=1)

    leaky.causal = True  # claims to be causal, as a buggy mask would
    registry.discover()
    monkeypatch.setitem(registry._COMPONENTS["mask"], "leaky", leaky)  # registered for this test only
    assert (1, 0) in leaks(causal_net("dit", 16, "adaln", mask="leaky"), 16)
    assert (3, 2) in leaks(causal_net("udit", 16, "adaln", mask="leaky"), 16)
    assert leaks(causal_net("udit", 16, "adaln", mask="bidirectional"), 16) != []


@pytest.mark.parametrize("causal", [False, True])
def test_resampling_is_the_stride_2_convolution_its_parameters_define(causal: bool) -> None:
    """Down- and upsampling compute as matmuls, but mean what torch's convolutions mean with the
    same parameters, so checkpoints saved before that change act the same."""
    from torch.nn import functional as F

    from udit.nn.udit import Downsample, Upsample

    torch.manual_seed(0)
    down, up, x = Downsample(8, causal), Upsample(16, 4), torch.randn(3, 16, 8)
    padded = F.pad(x.transpose(1, 2), (1, 0)) if causal else x.transpose(1, 2)
    merged = F.conv1d(padded, down.weight, down.bias, stride=2).transpose(1, 2)
    assert torch.allclose(down(x), merged, atol=1e-6)
    split = F.conv_transpose1d(merged.transpose(1, 2), up.weight, up.bias, stride=2).transpose(1, 2)
    assert torch.allclose(up(merged), split, atol=1e-6)


@pytest.mark.parametrize("backbone", ["udit", "dit"])
@pytest.mark.parametrize("block", ["adaln", "cross_attn", "film"])
def test_conditioning_computed_beforehand_gives_the_networks_own_output(backbone: str, block: str) -> None:
    """A sampler computes every block's conditioning for all its steps in one batch: sliced per step,
    it must give what the network computes for itself, and carry all the step and condition do."""
    args = dict(action_dim=DA, horizon=H, cond_dim=DC, n_obs_steps=TO, width=W, depth=[1, 1, 1], head_dim=8,
                block=block)
    net = randomise(registry.build("backbone", backbone, **args)).eval()
    x, _, c = inputs()
    steps = torch.tensor([90, 40, 3])
    batched = net.conditions(steps.repeat_interleave(2), c.repeat(3, 1, 1))  # rows step-major, as the policy's
    for i, t in enumerate(steps):
        own = net(x, t.expand(2), c)
        given = net(x, t.expand(2), c, [k[2 * i:2 * i + 2] for k in batched])
        assert torch.allclose(given, own, atol=1e-5)
        assert not torch.allclose(net(x, t.expand(2), c, [k[2 * i:2 * i + 2].flip(0) for k in batched]), own)


def stage_shapes(model: nn.Module) -> tuple[list, list]:
    encoder, decoder = [], []
    for stage in model.encoder:
        stage.register_forward_hook(lambda m, i, o: encoder.append(tuple(o.shape[1:])))
    for stage in model.decoder:
        stage.register_forward_hook(lambda m, i, o: decoder.append(tuple(o.shape[1:])))
    model(*inputs())
    return encoder, decoder


def test_encoder_stages_halve_length_and_double_width() -> None:
    encoder, decoder = stage_shapes(build())
    assert encoder == [(32, W), (16, 2 * W), (8, 4 * W)]
    assert [length for length, _ in decoder] == [16, 32]


def test_asymmetric_decoder_keeps_penultimate_width() -> None:
    _, decoder = stage_shapes(build(decoder="asymmetric"))
    assert decoder == [(16, 2 * W), (32, 2 * W)]


def test_symmetric_decoder_halves_last_width() -> None:
    _, decoder = stage_shapes(build(decoder="symmetric"))
    assert decoder == [(16, 2 * W), (32, W)]


def test_each_stage_has_its_own_condition_embedding() -> None:
    model = build()
    embedders = [stage.condition for stage in [*model.encoder, *model.decoder]]
    assert len({id(e) for e in embedders}) == 5
    assert [e.time.mlp[-1].out_features for e in embedders] == [W, 2 * W, 4 * W, 2 * W, 2 * W]


def test_fresh_adaln_model_predicts_zeros() -> None:
    model = build(block="adaln")
    x, t, c = inputs()
    assert torch.equal(model(x, t, c), torch.zeros(2, H, DA))
    for stage in [*model.encoder, *model.decoder]:
        for block in stage.blocks:
            assert torch.count_nonzero(block.modulation[-1].weight) == 0


@pytest.mark.parametrize("block", ["adaln", "cross_attn", "film"])
def test_every_parameter_gets_a_gradient(block: str) -> None:
    """No unused parameters: DDP needs none, and a dead branch would be a bug."""
    model = randomise(build(block=block))
    x, t, c = inputs()
    model(x, t, c).pow(2).mean().backward()
    assert [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()] == []


def test_horizon_must_divide_into_stages() -> None:
    with pytest.raises(ValueError, match="divisible by 4"):
        build(horizon=30)


def test_masks() -> None:
    assert registry.build("mask", "bidirectional", length=4) is None
    causal = registry.build("mask", "causal", length=3)
    assert causal.tolist() == [[True, False, False], [True, True, False], [True, True, True]]
