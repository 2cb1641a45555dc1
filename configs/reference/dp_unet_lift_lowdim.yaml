# DP-U at Diffusion Policy's own Lift low-dim settings (its lift_lowdim U-Net task config): the 1-D
# conditional U-Net with widths 256/512/1024 and two residual blocks per level, kernel 5, 8 GroupNorm groups, a 256-wide step
# embedding and FiLM scale + bias, conditioned on the two raw 19-D observation steps (identity
# encoder, 38 numbers), DDPM with 100 inference steps. Its noise network has the reference's
# 65.8M parameters (`udit params --config configs/reference/dp_unet_lift_lowdim.yaml`).
# This is the GPU-sized reference; configs/cpu/dp_unet.yaml is the laptop-sized counterpart.
base: ../udit.yaml
trainer:
  max_steps: 100000
  default_root_dir: runs/reference_dp_unet_lift_lowdim
  check_val_every_n_epoch: 50
model:
  backbone: unet
  width: 256
  depth: [2, 2, 2]
  backbone_kwargs:
    step_dim: 256
    kernel_size: 5
    n_groups: 8
    predict_scale: true
  obs_encoder: identity
  sampler: ddpm
  num_inference_steps: 100
  lr: 0.0001
  warmup_steps: 500
checkpoint:
  every_n_epochs: 50
rollout:
  n_episodes: 50
