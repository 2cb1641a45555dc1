"""DiffusionPolicy: learning signal, acting in environment units, EMA, and registry-built ablations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from udit.policy import DiffusionPolicy
from udit.training.datamodule import RobomimicDataModule
from udit.training.ema import EMA, ema_decay


def small_policy(dm: RobomimicDataModule, **kwargs) -> DiffusionPolicy:
    args = dict(width=16, depth=[1, 1, 1], head_dim=8, horizon=16, n_obs_steps=2, n_action_steps=8,
                action_dim=dm.action_dim, obs_shapes=dm.obs_shapes, env_args=dm.env_args, warmup_steps=0)
    return DiffusionPolicy(**{**args, **kwargs})


@pytest.fixture()
def dm(lift_hdf5: Path) -> RobomimicDataModule:
    dm = RobomimicDataModule(path=str(lift_hdf5), horizon=16, n_obs_steps=2, n_action_steps=8, batch_size=32)
    dm.setup("fit")
    return dm


def test_loss_falls_when_fitting_a_batch(dm: RobomimicDataModule) -> None:
    torch.manual_seed(0)
    policy = small_policy(dm)
    policy.normalizer.fit(dm.stats())
    batch = next(iter(dm.train_dataloader()))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    generator = lambda: torch.Generator().manual_seed(0)  # noqa: E731 - the same noise every step
    first = policy.loss(batch, generator()).item()
    for _ in range(60):
        optimizer.zero_grad()
        policy.loss(batch, generator()).backward()
        optimizer.step()
    assert policy.loss(batch, generator()).item() < 0.5 * first


def test_predict_action_returns_the_executed_slice_in_env_units(dm: RobomimicDataModule) -> None:
    policy = small_policy(dm).eval()
    policy.normalizer.fit(dm.stats())
    batch = next(iter(dm.train_dataloader()))
    obs = {k: v[:3] for k, v in batch["obs"].items()}
    action = policy.predict_action(obs, torch.Generator().manual_seed(0))
    assert action.shape == (3, 8, 7)
    stats = dm.stats()["action"]
    # A fresh (zero-output) network denoises to clipped samples: inside the training range.
    assert (action >= stats["min"] - 1e-4).all() and (action <= stats["max"] + 1e-4).all()
    again = policy.predict_action(obs, torch.Generator().manual_seed(0))
    assert torch.equal(action, again)  # DDIM from seeded noise is deterministic


def test_predict_action_needs_a_fitted_normaliser_and_every_key(dm: RobomimicDataModule) -> None:
    from udit.errors import UditError

    policy = small_policy(dm)
    obs = {k: v[:1] for k, v in next(iter(dm.train_dataloader()))["obs"].items()}
    with pytest.raises(UditError, match="never fitted"):
        policy.predict_action(obs)
    policy.normalizer.fit(dm.stats())
    obs.pop("object")
    with pytest.raises(UditError, match="missing key"):
        policy.predict_action(obs)


@pytest.mark.parametrize("overrides", [{"block": "cross_attn"}, {"block": "film"}, {"mask": "causal"},
                                        {"decoder": "symmetric"}, {"sampler": "ddpm", "num_inference_steps": 5}])
def test_ablations_build_and_act(dm: RobomimicDataModule, overrides: dict) -> None:
    policy = small_policy(dm, **overrides)
    policy.normalizer.fit(dm.stats())
    batch = next(iter(dm.train_dataloader()))
    policy.loss(batch).backward()
    assert policy.predict_action({k: v[:1] for k, v in batch["obs"].items()}).shape == (1, 8, 7)


@pytest.mark.parametrize("overrides", [{}, {"sampler": "ddpm", "num_inference_steps": 7},
                                       {"sampler": "dpmsolver++", "num_inference_steps": 4},
                                       {"objective": "flow", "sampler": "euler", "num_inference_steps": 3},
                                       {"backbone": "dit", "depth": [2], "num_inference_steps": 5}])
def test_a_chunks_flops_extended_from_two_steps_are_the_whole_chunks(dm: RobomimicDataModule,
                                                                     overrides: dict) -> None:
    """udit params counts one and two sampling steps and extends them; counting the whole chunk
    (the base class, which runs it) gives the same number, encoder and every step's condition included."""
    from udit.policy import Policy

    policy = small_policy(dm, **overrides)
    whole = Policy.inference_flops(policy)["per_chunk"]
    assert policy.inference_flops()["per_chunk"] == whole
    assert policy.hparams.num_inference_steps == overrides.get("num_inference_steps", 10)  # left as it was


def test_ema_decay_warms_up_then_caps() -> None:
    assert ema_decay(0) == 0.0
    assert 0.9 < ema_decay(100) < ema_decay(1000) < 0.9999
    assert ema_decay(10**9) == 0.9999


def test_ema_averages_weights_but_copies_buffers(dm: RobomimicDataModule) -> None:
    policy = small_policy(dm)
    ema = EMA()
    from torch.optim.swa_utils import AveragedModel

    ema._average_model = AveragedModel(policy, use_buffers=False, multi_avg_fn=ema._update)
    ema._average_model.update_parameters(policy)
    policy.normalizer.fit(dm.stats())
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(1.0)
    ema._average_model.update_parameters(policy)
    averaged = ema.averaged_module()
    decay = ema_decay(1)
    p0, a0 = next(policy.parameters()), next(averaged.parameters())
    assert torch.allclose(a0, p0 - decay * 1.0, atol=1e-6)
    assert bool(averaged.normalizer.fitted)  # buffers follow the live model exactly
    assert torch.equal(averaged.normalizer.ranges["action"].scale, policy.normalizer.ranges["action"].scale)


def test_act_executes_each_chunk_for_n_action_steps_then_predicts_again(dm: RobomimicDataModule,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The policy owns receding-horizon acting: its window of observations and its action queue."""
    policy = small_policy(dm, n_action_steps=3).eval()
    policy.normalizer.fit(dm.stats())
    windows: list[dict] = []

    def predict(window: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        windows.append(window)
        return torch.arange(3.0)[None, :, None].expand(1, 3, 7) + 10 * len(windows)

    monkeypatch.setattr(policy, "predict_action", predict)
    frames = [{k: v[i] for k, v in dm.train_demos.obs.items()} for i in range(7)]
    policy.reset(None, seed=0)
    actions = [policy.act(obs)[0] for obs in frames]
    assert actions == [10, 11, 12, 20, 21, 22, 30]  # a new chunk every third step
    assert len(windows) == 3 and windows[0]["object"].shape == (1, 2, *dm.obs_shapes["object"])
    first = frames[0]["object"]
    assert torch.equal(windows[0]["object"][0], torch.from_numpy(np.stack([first, first])))  # the start is padded
    # The window at step 3 holds steps 2 and 3: the last observation is the current one.
    assert torch.equal(windows[1]["object"][0], torch.from_numpy(np.stack([frames[2]["object"], frames[3]["object"]])))
    policy.reset(None, seed=0)
    assert policy.act(frames[5])[0] == 40 and len(windows) == 4  # a new episode starts with an empty queue


def test_acting_is_reproducible_per_seed(dm: RobomimicDataModule) -> None:
    torch.manual_seed(0)
    policy = small_policy(dm).eval()
    policy.normalizer.fit(dm.stats())
    for p in policy.noise_net.parameters():
        torch.nn.init.normal_(p, std=0.05)
    obs = {k: v[0] for k, v in dm.train_demos.obs.items()}

    def episode(seed: int) -> list:
        policy.reset(None, seed=seed)
        return [policy.act(obs).tolist() for _ in range(9)]

    assert episode(3) == episode(3) and episode(3) != episode(4)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_acting_for_several_environments_in_one_call_gives_each_its_own_episode(dm: RobomimicDataModule,
                                                                               sampler: str) -> None:
    """A vectorised evaluation acts for N environments at once; each seed still draws its own noise,
    even DDPM's at every step, so each environment acts as it would alone."""
    torch.manual_seed(0)
    policy = small_policy(dm, sampler=sampler, num_inference_steps=5).eval()
    policy.normalizer.fit(dm.stats())
    for p in policy.noise_net.parameters():
        torch.nn.init.normal_(p, std=0.05)
    starts = [{k: v[i] for k, v in dm.train_demos.obs.items()} for i in (0, 5, 9)]
    alone = []
    for seed, obs in zip([3, 4, 5], starts):
        policy.reset(None, seed=seed)
        alone.append([policy.act(obs) for _ in range(9)])
    policy.reset_envs([3, 4, 5])
    together = [policy.act_envs(starts) for _ in range(9)]
    assert np.allclose(np.array(alone), np.array(together).swapaxes(0, 1), atol=1e-5)
    assert not np.allclose(alone[0], alone[1])
