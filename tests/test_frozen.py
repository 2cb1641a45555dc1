"""Frozen acting: where the weights do not change, a chunk is one ONNX Runtime graph, and it is the
chunk eager PyTorch samples from the same noise, for every backbone and deterministic sampler."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from udit import registry
from udit.policy import ACTPolicy, DiffusionPolicy
from udit.samplers import dpm_solver

OBS = {"object": [10], "robot0_eef_pos": [3]}
# Normalised units span [-1, 1]; ONNX Runtime fuses and reorders float32 arithmetic, so a chunk may
# differ from eager's in its last bits (measured: at most 4e-7 at DDIM-10), never by more than this.
ATOL = 1e-5


def trained_looking(policy: DiffusionPolicy | ACTPolicy) -> DiffusionPolicy | ACTPolicy:
    """``policy`` with weights that move its output (a fresh network's zero-initialised output layers
    would make every chunk the noise itself), and a fitted normaliser."""
    torch.manual_seed(1)
    with torch.no_grad():
        for p in policy.parameters():
            p.normal_(0.0, 0.05)
    stats = {k: {"min": -torch.ones(d[0]), "max": torch.ones(d[0])} for k, d in OBS.items()}
    policy.normalizer.fit({**stats, "action": {"min": -torch.ones(7), "max": torch.ones(7)}})
    return policy.eval()


def window(batch: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return {k: torch.rand(batch, 2, *s, generator=g) * 2 - 1 for k, s in OBS.items()}


def both(policy: DiffusionPolicy | ACTPolicy, batch: int = 1, seed: int = 7) -> tuple[torch.Tensor, torch.Tensor]:
    """The eager and the frozen chunk from the same observations and the same seeded noise."""
    eager = policy.set_acting("eager").env_chunk(window(batch), torch.Generator().manual_seed(seed))
    policy.set_acting("frozen")
    assert policy.acting == "frozen", policy.acting_note
    return eager, policy.env_chunk(window(batch), torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("backbone", ["udit", "dit", "unet", "transformer"])
def test_a_frozen_chunk_is_the_eager_chunk_for_every_backbone(backbone: str) -> None:
    unet = {"width": 16, "depth": [1, 1], "backbone_kwargs": {"step_dim": 32, "n_groups": 4}}
    small = unet if backbone == "unet" else {"width": 32, "head_dim": 16}
    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, backbone=backbone, num_inference_steps=4, **small))
    eager, frozen = both(policy)
    assert eager.abs().max() > 0.05  # the network moved the chunk: the comparison means something
    torch.testing.assert_close(frozen, eager, atol=ATOL, rtol=0)


DETERMINISTIC = [("epsilon", "ddim"), ("epsilon", "dpmsolver++"), ("epsilon", "unipc"), ("flow", "euler")]


@pytest.mark.parametrize("objective, sampler", DETERMINISTIC)
@pytest.mark.parametrize("steps", [1, 3])
def test_a_frozen_chunk_is_the_eager_chunk_for_every_deterministic_sampler(objective: str, sampler: str,
                                                                          steps: int) -> None:
    assert sorted(s for _, s in DETERMINISTIC) == sorted(
        n for n in registry.names("scheduler") if registry.get("scheduler", n).deterministic)
    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16, objective=objective,
                                             sampler=sampler, num_inference_steps=steps))
    eager, frozen = both(policy)
    torch.testing.assert_close(frozen, eager, atol=ATOL, rtol=0)


def test_each_row_of_a_batch_keeps_its_own_generators_noise_when_frozen() -> None:
    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16, num_inference_steps=2))
    obs = window(3)
    generators = [torch.Generator().manual_seed(s) for s in (5, 6, 7)]
    eager = policy.set_acting("eager").env_chunk(obs, [torch.Generator().manual_seed(s) for s in (5, 6, 7)])
    frozen = policy.set_acting("frozen").env_chunk(obs, generators)
    torch.testing.assert_close(frozen, eager, atol=ATOL, rtol=0)
    alone = policy.env_chunk({k: v[1:2] for k, v in obs.items()}, [torch.Generator().manual_seed(6)])
    torch.testing.assert_close(alone[0], frozen[1], atol=ATOL, rtol=0)  # another batch size: its own graph


def test_act_is_frozen_too() -> None:
    policy = trained_looking(ACTPolicy(obs_shapes=OBS, width=32, n_heads=2, ff_dim=64, enc_layers=1, dropout=0.0))
    eager, frozen = both(policy)
    torch.testing.assert_close(frozen, eager, atol=ATOL, rtol=0)


def test_ddpm_draws_noise_at_every_step_so_it_acts_eagerly_and_says_why() -> None:
    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16, sampler="ddpm",
                                             num_inference_steps=4))
    policy.set_acting("frozen")
    assert policy.acting == "eager" and policy._frozen is None
    assert "ddpm sampler draws fresh noise at every step" in policy.acting_line()
    # Switched to a deterministic sampler, the same policy freezes.
    policy.set_sampling("ddim")
    assert policy.set_acting("frozen").acting == "frozen"
    assert policy.acting_line().startswith("acting: frozen")


def test_weights_changed_after_freezing_are_the_ones_that_act() -> None:
    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16, num_inference_steps=2))
    policy.set_acting("frozen")
    before = policy.env_chunk(window(), torch.Generator().manual_seed(1))
    with torch.no_grad():
        for p in policy.noise_net.parameters():
            p.mul_(1.5)  # a fine-tune after loading: the traced graph holds the old weights
    after = policy.env_chunk(window(), torch.Generator().manual_seed(1))
    eager = policy.set_acting("eager").env_chunk(window(), torch.Generator().manual_seed(1))
    assert not torch.allclose(before, after, atol=1e-3)
    torch.testing.assert_close(after, eager, atol=ATOL, rtol=0)


def test_thresholding_at_one_is_the_clamp_diffusers_computes() -> None:
    ours = dpm_solver()
    x = torch.randn(4, 16, 7) * 3
    from diffusers import DPMSolverMultistepScheduler

    theirs = DPMSolverMultistepScheduler.from_config(ours.config)
    assert torch.equal(ours._threshold_sample(x), theirs._threshold_sample(x))


def test_an_unknown_acting_mode_is_refused() -> None:
    policy = DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16)
    with pytest.raises(Exception, match="--acting 'fast': expected one of frozen, eager"):
        policy.set_acting("fast")


@pytest.mark.slow
def test_a_frozen_policy_acts_out_the_eager_episode_and_its_workers_act_frozen(lift_hdf5) -> None:
    """Seeded Lift episodes, step by step: the actions a frozen policy sends are eager's to float
    tolerance, in this process and in worker processes (each traces its own graph)."""
    from test_rollout import moving_policy

    from udit.sim.env import make_env
    from udit.sim.episode import run_episode
    from udit.sim.rollouts import roll_out

    policy = moving_policy(lift_hdf5, num_inference_steps=4).eval()
    env_args = policy.hparams.env_args
    env = make_env(env_args)
    actions = {}
    for mode in ("eager", "frozen"):
        policy.set_acting(mode)
        episodes = [run_episode(policy, env, "Lift", seed, 24, record=True) for seed in (11, 12)]
        actions[mode] = np.stack([e.demo.actions for e in episodes])
    env.close()
    assert np.abs(actions["eager"]).max() > 0.05
    np.testing.assert_allclose(actions["frozen"], actions["eager"], atol=1e-4, rtol=0)
    in_workers = roll_out(policy, env_args, [11, 12], 24, n_workers=2).episodes
    here = roll_out(policy, env_args, [11, 12], 24).episodes
    assert [(e.seed, e.success, e.length, e.error) for e in in_workers] == \
        [(e.seed, e.success, e.length, e.error) for e in here]


def test_reading_the_sampling_back_keeps_the_traced_graph_and_a_change_traces_anew() -> None:
    """udit serve traces its batch-1 graph before the first request and then reads the sampling back
    (with_sampling with nothing to change): the graph it traced must be the one that answers."""
    from udit.checkpoints import with_sampling

    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16, num_inference_steps=2))
    policy.set_acting("frozen").prepare_acting(1)
    graph = policy._frozen
    assert len(graph.sessions) == 1
    with_sampling(policy, None, None)
    assert policy._frozen is graph and len(graph.sessions) == 1
    policy.set_sampling(num_inference_steps=3)  # another step count: another graph
    assert policy._frozen is not graph and policy._frozen.sessions == {} and policy.acting == "frozen"


def test_the_graph_traced_before_the_first_request_answers_a_simulators_float64_observations() -> None:
    """udit serve and udit eval trace their graph before acting; robosuite's observations are float64,
    and the first of them must not wait for a second trace (it once did: 12 s at an episode's first step)."""
    policy = trained_looking(DiffusionPolicy(obs_shapes=OBS, width=32, head_dim=16, num_inference_steps=2))
    policy.set_acting("frozen").prepare_acting(1)
    graph = policy._frozen
    doubles = {k: v.double() for k, v in window().items()}
    frozen = policy.env_chunk(doubles, torch.Generator().manual_seed(7))
    assert policy._frozen is graph and len(graph.sessions) == 1
    eager = policy.set_acting("eager").env_chunk(doubles, torch.Generator().manual_seed(7))
    torch.testing.assert_close(frozen, eager, atol=ATOL, rtol=0)
