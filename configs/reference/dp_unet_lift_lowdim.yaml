# DP-U at Diffusion Policy's own Lift low-dim settings (its lift_lowdim U-Net task config): the 1-D
# conditional U-Net with down_dims 256/512/1024, kernel 5, 8 GroupNorm groups, a 256-wide step
# embedding and FiLM scale + bias, conditioned on the two raw 19-D observation steps (identity
# encoder, 38 numbers), DDPM with 100 inference steps. Its noise network has the reference's
# 65.8M parameters (`udit params --config configs/reference/dp_unet_lift_lowdim.yaml`).
# This is the GPU-sized reference; configs/cpu/dp_unet.yaml is the laptop-sized counterpart.
seed_everything: 0
trainer:
  max_steps: 100000
  default_root_dir: runs/reference_dp_unet_lift_lowdim
  check_val_every_n_epoch: 50
  log_every_n_steps: 10
  num_sanity_val_steps: 0
model:
  backbone: unet
  backbone_kwargs:
    down_dims: [256, 512, 1024]
    step_dim: 256
    kernel_size: 5
    n_groups: 8
    predict_scale: true
  obs_encoder: identity
  horizon: 16
  n_obs_steps: 2
  n_action_steps: 8
  num_train_timesteps: 100
  beta_schedule: squaredcos_cap_v2
  sampler: ddpm
  num_inference_steps: 100
  lr: 0.0001
  weight_decay: 1.0e-06
  betas: [0.95, 0.999]
  warmup_steps: 500
data:
  path: null
  obs_keys: [object, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  batch_size: 256
  demo_task: Lift
  demo_episodes: 100
ema:
  power: 0.75
  max_decay: 0.9999
checkpoint:
  every_n_epochs: 50
  save_top_k: 1
  save_last: true
  save_on_train_epoch_end: true
rollout:
  every_n_epochs: 50
  n_episodes: 50
  max_steps: 400
wandb:
  mode: auto
  project: udit
