"""Few-step sampling: each objective's samplers invert it at any number of steps, and a trained
policy's sampler and step count change at evaluation without retraining."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch import Tensor, nn

from udit import registry
from udit.checkpoints import load_policy, with_sampling
from udit.cli import main
from udit.errors import UditError
from udit.policy import ACTPolicy, DiffusionPolicy

OBS = {"object": [10]}
PAIRS = [("epsilon", "ddpm"), ("epsilon", "ddim"), ("epsilon", "dpmsolver++"), ("epsilon", "unipc"),
         ("flow", "euler")]


class ExactNetwork(nn.Module):
    """The noise network that is exactly right when every demonstration is the chunk ``x0``: epsilon,
    the noise that separates x from x0 at the schedule's step t; flow, the velocity (x - x0) / s."""

    def __init__(self, policy: DiffusionPolicy, x0: Tensor) -> None:
        super().__init__()
        self.policy, self.x0 = [policy], x0

    def forward(self, x: Tensor, t: Tensor, cond: Tensor) -> Tensor:
        policy = self.policy[0]
        if policy.hparams.objective == "epsilon":
            alpha_bar = policy.objective.schedule.alphas_cumprod[t.long()].view(-1, 1, 1)
            return (x - alpha_bar.sqrt() * self.x0) / (1 - alpha_bar).sqrt()
        s = (t / policy.hparams.num_train_timesteps).view(-1, 1, 1)
        return (x - self.x0) / s


def policy_with_exact_network(objective: str, sampler: str) -> tuple[DiffusionPolicy, Tensor]:
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_shapes=OBS, objective=objective, sampler=sampler)
    x0 = torch.rand(16, 7) * 1.8 - 0.9  # inside the [-1, 1] the epsilon samplers clip to
    policy.noise_net = ExactNetwork(policy, x0)
    return policy, x0


def all_samplers_are_tested() -> None:
    assert sorted(name for _, name in PAIRS) == registry.names("scheduler")


@pytest.mark.parametrize("objective, sampler", PAIRS)
@pytest.mark.parametrize("steps", [1, 2, 4, 10])
def test_every_sampler_recovers_the_chunk_from_an_exact_network_at_any_number_of_steps(
        objective: str, sampler: str, steps: int) -> None:
    all_samplers_are_tested()
    policy, x0 = policy_with_exact_network(objective, sampler)
    policy.set_sampling(num_inference_steps=steps)
    chunk = policy.normalized_chunk(torch.zeros(3, 2, 64), torch.Generator().manual_seed(1))
    assert torch.allclose(chunk, x0.expand(3, -1, -1), atol=2e-3), (chunk - x0).abs().max()


@pytest.mark.parametrize("sampler", [s for o, s in PAIRS if o == "epsilon"])
@pytest.mark.parametrize("steps", [1, 2, 4])
def test_trailing_spacing_starts_from_the_noisiest_step_and_still_recovers_the_chunk(sampler: str, steps: int) -> None:
    """--model.timestep_spacing trailing: K steps start at the last training step (99) and end near 0,
    where leading DDIM starts at 0 for one step and at 50 for two."""
    policy, x0 = policy_with_exact_network("epsilon", sampler)
    policy.set_sampling(num_inference_steps=steps, timestep_spacing="trailing")
    assert policy.hparams.timestep_spacing == "trailing"
    policy.sampler.set_timesteps(steps)
    assert int(policy.sampler.timesteps[0]) == 99
    chunk = policy.normalized_chunk(torch.zeros(3, 2, 64), torch.Generator().manual_seed(1))
    assert torch.allclose(chunk, x0.expand(3, -1, -1), atol=2e-3), (chunk - x0).abs().max()
    if sampler == "ddim":
        leading = DiffusionPolicy(obs_shapes=OBS, num_inference_steps=steps, timestep_spacing="leading").sampler
        leading.set_timesteps(steps)
        assert int(leading.timesteps[0]) == {1: 0, 2: 50, 4: 75}[steps]


def test_timestep_spacing_is_refused_where_no_sampler_takes_it_and_recorded_where_one_does() -> None:
    with pytest.raises(UditError, match=r"`timestep_spacing`='trailing' does not apply to scheduler 'euler', "
                                        r"which takes no timestep_spacing"):
        DiffusionPolicy(obs_shapes=OBS, objective="flow", sampler="euler", timestep_spacing="trailing")
    with pytest.raises(UditError, match=r"`timestep_spacing`='middle': expected one of leading, linspace, "
                                        r"trailing"):
        DiffusionPolicy(obs_shapes=OBS).set_sampling(timestep_spacing="middle")
    policy = DiffusionPolicy(obs_shapes=OBS)
    assert with_sampling(policy, None, 2, None)["timestep_spacing"] == "leading"  # DDIM's own, as run
    assert with_sampling(policy, "unipc", None, "trailing") == {
        "objective": "epsilon", "sampler": "unipc", "num_inference_steps": 2, "timestep_spacing": "trailing"}
    copy = DiffusionPolicy.rebuild(dict(policy.hparams), policy.state_dict())  # as a worker rebuilds it
    assert copy.sampler.config.timestep_spacing == "trailing"
    flow = DiffusionPolicy(obs_shapes=OBS, objective="flow", sampler="euler")
    assert with_sampling(flow, None, 2)["timestep_spacing"] is None


@pytest.mark.parametrize("sampler", [s for o, s in PAIRS if o == "epsilon"])
@pytest.mark.parametrize("steps", [1, 2, 10])
def test_every_epsilon_sampler_keeps_the_chunk_in_the_normalisers_range_whatever_the_network(sampler: str,
                                                                                              steps: int) -> None:
    """From near-pure noise an epsilon network's clean-chunk estimate is divided by a tiny
    sqrt(alpha_bar): unclipped, DPM-Solver++ and UniPC returned actions in the thousands (0.00 on Lift)."""
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_shapes=OBS, sampler=sampler).eval()
    for p in policy.noise_net.parameters():
        torch.nn.init.normal_(p, std=0.2)  # an untrained, badly wrong network
    policy.set_sampling(num_inference_steps=steps)
    chunk = policy.normalized_chunk(torch.randn(4, 2, 64), torch.Generator().manual_seed(0))
    assert chunk.abs().max() <= 1 + 1e-5


@pytest.mark.parametrize("objective", ["epsilon", "flow"])
def test_each_objective_trains_the_network_towards_what_its_samplers_invert(objective: str) -> None:
    """The training target is what the exact network predicts at the corrupted chunk and its step,
    so the objective and its samplers agree on the noise convention and the step scale."""
    sampler = next(s for o, s in PAIRS if o == objective)
    policy, x0 = policy_with_exact_network(objective, sampler)
    corrupted = policy.objective.corrupt(x0.expand(512, -1, -1), torch.Generator().manual_seed(2))
    predicted = policy.noise_net(corrupted.sample, corrupted.timestep, None)
    assert torch.allclose(predicted, corrupted.target, atol=1e-3)
    steps = corrupted.timestep.float() / policy.hparams.num_train_timesteps
    assert 0 <= steps.min() and steps.max() <= 1 and steps.std() > 0.2  # the whole range of noise levels


def test_flow_draws_noisy_levels_more_often_than_clean_ones() -> None:
    policy = DiffusionPolicy(obs_shapes=OBS, objective="flow", sampler="euler")
    t = policy.objective.corrupt(torch.zeros(20000, 16, 7), torch.Generator().manual_seed(3)).timestep / 100
    assert abs(t.mean().item() - 0.6) < 0.01  # Beta(1.5, 1) has mean 0.6
    assert (t > 0.5).float().mean() > 0.6


def test_a_sampler_must_invert_the_objective_and_flow_takes_no_beta_schedule() -> None:
    with pytest.raises(UditError, match=r"`sampler`=euler does not apply to `objective`=epsilon: "
                                        r"it samples flow networks; choose one of ddim, ddpm, dpmsolver\+\+, unipc"):
        DiffusionPolicy(obs_shapes=OBS, sampler="euler")
    with pytest.raises(UditError, match=r"`beta_schedule`='linear' does not apply to objective 'flow'"):
        DiffusionPolicy(obs_shapes=OBS, objective="flow", sampler="euler", beta_schedule="linear")
    with pytest.raises(UditError, match=r"`num_inference_steps`=101: must be in 1\.\.num_train_timesteps"):
        DiffusionPolicy(obs_shapes=OBS, num_inference_steps=101)
    # A flow network is integrated continuously: any number of steps.
    DiffusionPolicy(obs_shapes=OBS, objective="flow", sampler="euler", num_inference_steps=500)


def test_fit_refuses_a_sampler_of_another_objective_in_one_line_before_reading_data(tmp_path: Path,
                                                                                    udit_here: Callable) -> None:
    done = udit_here("fit", "--model.objective", "flow", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["udit: error: --model.sampler=ddim does not apply to "
                                                "--model.objective=flow: it samples epsilon networks; choose one "
                                                "of euler"]
    assert list(tmp_path.iterdir()) == []


def test_a_changed_sampling_takes_effect_and_survives_a_rebuild_from_the_hyperparameters() -> None:
    """Evaluation workers rebuild the policy from its hyperparameters: they must sample the same way."""
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_shapes=OBS).eval()
    cond = torch.randn(2, 2, 64)
    before = policy.normalized_chunk(cond, torch.Generator().manual_seed(0))
    policy.set_sampling("dpmsolver++", 3)
    after = policy.normalized_chunk(cond, torch.Generator().manual_seed(0))
    assert not torch.allclose(before, after)
    copy = DiffusionPolicy.rebuild(dict(policy.hparams), policy.state_dict()).eval()
    assert (copy.hparams.sampler, copy.hparams.num_inference_steps) == ("dpmsolver++", 3)
    assert torch.equal(copy.normalized_chunk(cond, torch.Generator().manual_seed(0)), after)


@pytest.mark.parametrize("backbone", ["udit", "dit", "unet"])
def test_conditioning_batched_over_the_sampling_steps_samples_the_same_chunk(backbone: str) -> None:
    """The batched conditioning (in groups of any size) is a speed-up only: the chunk is the one that
    computing it at every step gives, and a backbone without it (DP-U) samples as before."""
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_shapes=OBS, backbone=backbone, width=32, depth=[1, 1], num_inference_steps=5).eval()
    for p in policy.noise_net.parameters():
        nn.init.normal_(p, std=0.1)  # past the zero initialisation, so the chunk depends on every block
    cond = torch.randn(3, 2, 64)
    policy.sampler.set_timesteps(5)
    steps = policy.sampler.timesteps
    if backbone != "unet":
        own = [policy.noise_net.conditions(t.expand(3), cond) for t in steps]
        for max_rows in (1, 7, 256):
            grouped = policy.step_conditions(steps, cond, max_rows)
            assert len(grouped) == 5
            for mine, theirs in zip(grouped, own):
                assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(mine, theirs, strict=True))
    batched = policy.normalized_chunk(cond, torch.Generator().manual_seed(0))
    policy.step_conditions = lambda steps, cond: [None] * len(steps)  # the network computes its own
    assert torch.allclose(batched, policy.normalized_chunk(cond, torch.Generator().manual_seed(0)), atol=1e-5)


def test_compile_runs_the_network_through_torch_compile_and_each_copy_compiles_its_own(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """--model.compile takes effect in training and acting; the EMA callback's deep copy of the policy
    must call its own (averaged) weights, never the compiled wrapper of the original."""
    import copy

    compiled = []

    def fake_compile(module: nn.Module, mode: str | None = None):
        compiled.append(module)
        return lambda *args: module(*args) + 1.0  # marks the outputs that went through the wrapper

    monkeypatch.setattr(torch, "compile", fake_compile)
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_shapes=OBS, compile=True, width=32, depth=[1, 1])
    eager = DiffusionPolicy(obs_shapes=OBS, width=32, depth=[1, 1])
    assert compiled == []  # nothing compiles before it is used
    batch = {"obs": {"object": torch.randn(4, 2, 10)}, "action": torch.randn(4, 16, 7)}
    policy.normalizer.fit({"object": {"min": -torch.ones(10), "max": torch.ones(10)},
                           "action": {"min": -torch.ones(7), "max": torch.ones(7)}})
    policy.loss(batch)
    assert compiled == [policy.noise_net]
    average = copy.deepcopy(policy)
    average.network()
    assert compiled == [policy.noise_net, average.noise_net] and average.noise_net is not policy.noise_net
    assert policy.network() is policy.network()  # compiled once per network
    assert eager.network() is eager.noise_net


@pytest.mark.slow
def test_a_compiled_policy_samples_the_eager_policys_chunk() -> None:
    """The real torch.compile, with the batched conditioning as the network's input."""
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_shapes=OBS, width=32, depth=[1, 1], num_inference_steps=3).eval()
    for p in policy.noise_net.parameters():
        nn.init.normal_(p, std=0.1)
    cond = torch.randn(2, 2, 64)
    eager = policy.normalized_chunk(cond, torch.Generator().manual_seed(0))
    policy.hparams.compile = True
    assert torch.allclose(policy.normalized_chunk(cond, torch.Generator().manual_seed(0)), eager, atol=1e-5)
    assert policy.network() is not policy.noise_net


def test_act_refuses_sampling_flags() -> None:
    act = ACTPolicy(obs_shapes=OBS)
    with pytest.raises(UditError, match=r"--num_inference_steps does not apply to ACTPolicy, which predicts"):
        with_sampling(act, None, 2)
    with pytest.raises(UditError, match=r"--timestep_spacing does not apply to ACTPolicy"):
        with_sampling(act, None, None, "trailing")
    assert with_sampling(act, None, None) is None


@pytest.mark.slow
def test_a_flow_policy_trains_and_is_evaluated_at_any_number_of_steps(lift_hdf5: Path, tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture) -> None:
    main(["fit", "--data.path", str(lift_hdf5), "--trainer.default_root_dir", str(tmp_path), "--model.width", "16",
          "--model.head_dim", "8", "--data.batch_size", "32", "--model.objective", "flow", "--model.sampler", "euler",
          "--model.num_inference_steps", "4", "--trainer.max_steps", "4", "--rollout.n_episodes", "1",
          "--rollout.max_steps", "10", "--wandb.mode", "disabled", "--trainer.enable_progress_bar", "false"])
    ckpt = tmp_path / "version_0" / "checkpoints" / "last.ckpt"
    assert load_policy(ckpt).hparams.objective == "flow"
    out = tmp_path / "steps2.json"
    main(["eval", "--ckpt_path", str(ckpt), "--n_episodes", "1", "--max_steps", "10",
          "--model.num_inference_steps", "2", "--out", str(out)])
    assert "euler 2 steps" in capsys.readouterr().out
    assert json.loads(out.read_text())["sampling"] == {"objective": "flow", "sampler": "euler",
                                                       "num_inference_steps": 2, "timestep_spacing": None}
    refused = tmp_path / "refused.json"
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--ckpt_path", str(ckpt), "--sampler", "ddim", "--out", str(refused)])
    assert exit_info.value.code == 2 and not refused.exists()
    assert "--model.sampler=ddim does not apply to --model.objective=flow" in capsys.readouterr().err
