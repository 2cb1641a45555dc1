"""ACT: the L1 chunk objective, temporal ensembling, and training through the same CLI, rollouts and eval."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from udit.policy import ACTPolicy
from udit.training.datamodule import RobomimicDataModule


@pytest.fixture(scope="module")
def dm(lift_hdf5: Path) -> RobomimicDataModule:
    dm = RobomimicDataModule(path=str(lift_hdf5), horizon=16, batch_size=64)
    dm.setup("fit")
    return dm


def small_act(dm: RobomimicDataModule, **kwargs) -> ACTPolicy:
    torch.manual_seed(0)
    policy = ACTPolicy(width=32, n_heads=4, ff_dim=64, enc_layers=2, dec_layers=1, dropout=0.0, horizon=16,
                       action_dim=dm.action_dim, obs_shapes=dm.obs_shapes, env_args=dm.env_args, **kwargs)
    policy.normalizer.fit(dm.stats())
    return policy


def test_objective_is_l1_on_the_normalised_chunk(dm: RobomimicDataModule) -> None:
    policy = small_act(dm)
    batch = next(iter(dm.train_dataloader()))
    target = policy.normalizer.normalize("action", batch["action"])
    prediction = policy.transformer(policy.condition(batch["obs"]))
    assert torch.allclose(policy.loss(batch), F.l1_loss(prediction, target))
    assert not torch.allclose(policy.loss(batch), F.mse_loss(prediction, target))


def test_loss_falls_when_fitting_one_batch(dm: RobomimicDataModule) -> None:
    policy = small_act(dm)
    batch = next(iter(dm.train_dataloader()))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    first = policy.loss(batch).item()
    for _ in range(60):
        optimizer.zero_grad()
        policy.loss(batch).backward()
        optimizer.step()
    assert policy.loss(batch).item() < 0.5 * first


def test_chunk_is_deterministic_and_in_env_units(dm: RobomimicDataModule) -> None:
    policy = small_act(dm).eval()
    obs = {k: torch.from_numpy(v[:2])[None] for k, v in dm.train_demos.obs.items()}
    a, b = policy.predict_action(obs), policy.predict_action(obs)
    assert a.shape == (1, 8, 7) and torch.equal(a, b)


def test_temporal_ensemble_weights_older_chunks_more(dm: RobomimicDataModule, monkeypatch) -> None:
    m = 0.5
    policy = small_act(dm, temporal_ensemble=m, n_action_steps=1).eval()
    calls = iter(range(100))
    # Chunk number n predicts the value n for every step, so the ensemble's output shows its weights.
    policy.set_out_of_range("report")  # the chunks' values 0, 1, 2... lie outside the data's range, unclipped
    monkeypatch.setattr(policy, "env_chunk", lambda obs, generator=None: torch.full((1, 16, 7), float(next(calls))))
    obs = {}
    outputs = [policy.predict_action(obs)[0, 0, 0].item() for _ in range(3)]
    weights = [math.exp(-m * i) for i in range(3)]  # i = 0 is the oldest chunk
    assert outputs[0] == 0.0
    assert outputs[2] == pytest.approx(sum(w * n for w, n in zip(weights, range(3))) / sum(weights))
    assert policy.predict_action(obs).shape == (1, 1, 7)  # one action per call: it predicts every step
    policy.reset()
    assert policy.predict_action(obs)[0, 0, 0].item() == 4.0  # a new episode forgets the old chunks


def test_only_chunks_that_cover_the_step_are_averaged(dm: RobomimicDataModule, monkeypatch) -> None:
    policy = small_act(dm, temporal_ensemble=0.0, n_action_steps=1).eval()  # equal weights: a plain mean
    calls = iter(range(100))
    policy.set_out_of_range("report")  # the chunks' values 0, 1, 2... lie outside the data's range, unclipped
    monkeypatch.setattr(policy, "env_chunk", lambda obs, generator=None: torch.full((1, 16, 7), float(next(calls))))
    # After the observation window (To = 2) a chunk covers 15 steps, so call 20 averages calls 6..20.
    outputs = [policy.predict_action({})[0, 0, 0].item() for _ in range(21)]
    assert outputs[-1] == pytest.approx(sum(range(6, 21)) / 15)


def test_act_predicts_at_every_step_with_the_ensemble(dm: RobomimicDataModule, monkeypatch) -> None:
    policy = small_act(dm, temporal_ensemble=0.0, n_action_steps=1).eval()
    calls = iter(range(100))
    policy.set_out_of_range("report")  # the chunks' values 0, 1, 2... lie outside the data's range, unclipped
    monkeypatch.setattr(policy, "env_chunk", lambda obs, generator=None: torch.full((1, 16, 7), float(next(calls))))
    obs = {k: v[0] for k, v in dm.train_demos.obs.items()}
    policy.reset(None, seed=0)
    actions = [policy.act(obs)[0] for _ in range(3)]
    assert actions == [0.0, 0.5, 1.0]  # a new chunk each step, averaged with the ones before
