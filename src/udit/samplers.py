"""Training objectives (kind ``objective``) and the samplers that invert them (kind ``scheduler``).

An objective corrupts a clean (normalised) action chunk and names what the noise network must
predict from it; a sampler turns that prediction back into a chunk, starting from Gaussian noise,
in any number of steps. Every sampler serves exactly one objective (its ``objective`` attribute):

- ``epsilon``, DDPM's (Diffusion Policy's): the network predicts the added noise at a step of a
  discrete schedule. Samplers, all from diffusers: ``ddpm`` (ancestral, every step), ``ddim``,
  ``dpmsolver++`` and ``unipc`` (multistep solvers that keep their quality at few steps).
- ``flow``, rectified flow / conditional flow matching (as in pi0): the network predicts the
  velocity from noise to the chunk along a straight path. Sampler: ``euler``.

Both present the network with a step in [0, num_train_timesteps], so every backbone's step
embedding sees the same range whichever objective trained it.

The epsilon samplers take ``timestep_spacing``, diffusers' choice of which training steps K
sampling steps visit. ``None`` keeps each sampler's own (DDPM, DDIM: ``leading``; DPM-Solver++,
UniPC: ``linspace``). ``leading`` starts below the noisiest step (with 100 training steps, one
DDIM step evaluates pure noise as step 0 and two start at step 50); ``trailing`` starts at the
noisiest step (99, then 49), which is what few-step sampling from pure noise wants.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, TypeVar

import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, UniPCMultistepScheduler
from torch import Tensor

from udit.registry import register

T = TypeVar("T", bound=Callable[..., Any])


def samples(objective: str, deterministic: bool = True) -> Callable[[T], T]:
    """Mark a registered scheduler as a sampler for ``objective``'s networks; ``deterministic`` if its
    steps draw no noise (the chunk is a function of the initial noise alone, so a frozen graph of the
    whole loop samples it: :mod:`udit.frozen`)."""

    def decorator(factory: T) -> T:
        factory.objective = objective  # type: ignore[attr-defined]
        factory.deterministic = deterministic  # type: ignore[attr-defined]
        return factory

    return decorator


# ---- objectives ------------------------------------------------------------------------------------


class Corrupted(NamedTuple):
    """One training example of an objective: network input, its step, and the network's target."""

    sample: Tensor  # [B, T, Da]
    timestep: Tensor  # [B]
    target: Tensor  # [B, T, Da]


@register("objective", "epsilon")
class Epsilon:
    """DDPM: noise the chunk to a uniformly drawn step of the schedule; the target is the noise."""

    def __init__(self, num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2") -> None:
        self.schedule = ddpm(num_train_timesteps, beta_schedule)
        self.num_train_timesteps = num_train_timesteps

    def corrupt(self, action: Tensor, generator: torch.Generator | None = None) -> Corrupted:
        noise = torch.randn(action.shape, device=action.device, generator=generator)
        t = torch.randint(0, self.num_train_timesteps, (len(action),), device=action.device, generator=generator)
        return Corrupted(self.schedule.add_noise(action, noise, t), t, noise)


@register("objective", "flow")
class Flow:
    """Rectified flow: ``x_s = (1 - s) * action + s * noise`` for a noise level s in (0, 1]; the target
    is the velocity ``noise - action``, constant along the path, so a sampler can take big steps.

    s is drawn from Beta(1.5, 1), which favours the noisy end as pi0 does: a few-step sampler spends
    its first, largest step there. The network sees ``s * num_train_timesteps``.
    """

    def __init__(self, num_train_timesteps: int = 100) -> None:
        self.num_train_timesteps = num_train_timesteps

    def corrupt(self, action: Tensor, generator: torch.Generator | None = None) -> Corrupted:
        noise = torch.randn(action.shape, device=action.device, generator=generator)
        u = torch.rand(len(action), device=action.device, generator=generator)
        s = (1 - u).pow(2 / 3)  # Beta(1.5, 1) by its inverse CDF; 1 - u keeps s > 0
        mix = s[:, None, None]
        return Corrupted((1 - mix) * action + mix * noise, s * self.num_train_timesteps, noise - action)


# ---- samplers of the epsilon objective (diffusers) ------------------------------------------------

# Chunks live in the normaliser's [-1, 1]. From near-pure noise, an epsilon network's clean-chunk
# estimate divides by sqrt(alpha_bar), which is tiny there, so an unclipped solver returns values in
# the thousands (DDPM and DDIM clip with clip_sample). The multistep solvers clip by thresholding:
# at sample_max_value 1 it is a clamp to [-1, 1].
CLIP_X0 = dict(thresholding=True, dynamic_thresholding_ratio=0.995, sample_max_value=1.0)


class _Clamped:
    """Thresholding at ``sample_max_value`` 1 as the clamp it is: diffusers clamps the quantile it
    computes to [1, sample_max_value], so at 1 the quantile never matters and the result is
    ``clamp(x, -1, 1)``, bit for bit. Without the quantile the loop also exports to ONNX, which
    has no quantile operator (frozen acting, :mod:`udit.frozen`)."""

    def _threshold_sample(self, sample: Tensor) -> Tensor:
        if self.config.sample_max_value != 1.0:
            return super()._threshold_sample(sample)  # type: ignore[misc]
        return torch.clamp(sample, -1.0, 1.0)


class _DPMSolver(_Clamped, DPMSolverMultistepScheduler):
    pass


TIMESTEP_SPACINGS = ("leading", "linspace", "trailing")


@register("scheduler", "ddpm")
@samples("epsilon", deterministic=False)
def ddpm(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2",
         timestep_spacing: str | None = None) -> DDPMScheduler:
    """Diffusion Policy's DDPM: 100 steps, squared-cosine betas, clipped epsilon prediction."""
    return DDPMScheduler(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule,
                         prediction_type="epsilon", clip_sample=True, variance_type="fixed_small",
                         timestep_spacing=timestep_spacing or "leading")


@register("scheduler", "ddim")
@samples("epsilon")
def ddim(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2",
         timestep_spacing: str | None = None) -> DDIMScheduler:
    """Deterministic DDIM sampling over the same noise schedule (few steps at inference)."""
    return DDIMScheduler(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule,
                         prediction_type="epsilon", clip_sample=True, set_alpha_to_one=True, steps_offset=0,
                         timestep_spacing=timestep_spacing or "leading")


@register("scheduler", "dpmsolver++")
@samples("epsilon")
def dpm_solver(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2",
               timestep_spacing: str | None = None) -> DPMSolverMultistepScheduler:
    """DPM-Solver++ (2nd order, multistep), first order on its last step, as diffusers recommends
    for fewer than 15 steps; its clean-chunk predictions are clipped to [-1, 1] as DDPM's are."""
    return _DPMSolver(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule,
                                       prediction_type="epsilon", algorithm_type="dpmsolver++", solver_order=2,
                                       lower_order_final=True, timestep_spacing=timestep_spacing or "linspace",
                                       **CLIP_X0)


class _UniPC(_Clamped, UniPCMultistepScheduler):
    """UniPC is deterministic: its step takes no generator, which the policy passes to every sampler."""

    def step(self, model_output: Tensor, timestep: Any, sample: Tensor, generator: Any = None) -> Any:
        return super().step(model_output, timestep, sample)


@register("scheduler", "unipc")
@samples("epsilon")
def unipc(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2",
          timestep_spacing: str | None = None) -> UniPCMultistepScheduler:
    """UniPC (2nd order predictor-corrector, on the clean-sample prediction, clipped to [-1, 1])."""
    return _UniPC(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule, prediction_type="epsilon",
                  solver_order=2, predict_x0=True, lower_order_final=True,
                  timestep_spacing=timestep_spacing or "linspace", **CLIP_X0)


# ---- the sampler of the flow objective -------------------------------------------------------------


class _Step(NamedTuple):
    prev_sample: Tensor


@register("scheduler", "euler")
@samples("flow")
class FlowEuler:
    """Euler integration of a flow network's velocity from noise (s = 1) to the chunk (s = 0), in
    equal steps; the diffusers scheduler interface, so the policy samples every objective alike."""

    def __init__(self, num_train_timesteps: int = 100) -> None:
        self.num_train_timesteps = num_train_timesteps
        self.levels = torch.ones(1)
        self.timesteps = torch.ones(0)

    def set_timesteps(self, num_inference_steps: int) -> None:
        self.levels = torch.linspace(1.0, 0.0, num_inference_steps + 1)  # noise levels s, 1 -> 0
        self.timesteps = self.levels[:-1] * self.num_train_timesteps

    def step(self, velocity: Tensor, timestep: Tensor, sample: Tensor, generator: Any = None) -> _Step:
        i = int(torch.nonzero(self.timesteps == timestep.cpu())[0])
        return _Step(sample + (self.levels[i + 1] - self.levels[i]).item() * velocity)
