"""Noise schedulers (from diffusers), registered under the kind ``scheduler``.

Training always adds noise with DDPM; the registered name picks the sampler used at inference.
"""

from __future__ import annotations

from diffusers import DDIMScheduler, DDPMScheduler

from udit.registry import register


@register("scheduler", "ddpm")
def ddpm(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2",
         prediction_type: str = "epsilon", clip_sample: bool = True) -> DDPMScheduler:
    """Diffusion Policy's DDPM: 100 steps, squared-cosine betas, clipped epsilon prediction."""
    return DDPMScheduler(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule,
                         prediction_type=prediction_type, clip_sample=clip_sample, variance_type="fixed_small")


@register("scheduler", "ddim")
def ddim(num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2",
         prediction_type: str = "epsilon", clip_sample: bool = True) -> DDIMScheduler:
    """Deterministic DDIM sampling over the same noise schedule (few steps at inference)."""
    return DDIMScheduler(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule,
                         prediction_type=prediction_type, clip_sample=clip_sample, set_alpha_to_one=True,
                         steps_offset=0)
