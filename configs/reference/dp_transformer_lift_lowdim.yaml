# DP-T at Diffusion Policy's own Lift low-dim settings (its lift_lowdim transformer task config):
# 8 pre-norm decoder layers, 4 heads, width 256, attention dropout 0.3, causal self-attention and
# the t >= s - 1 memory mask over [step, obs 1, obs 2] condition tokens, horizon 10, two raw 19-D
# observation tokens (identity encoder); AdamW betas (0.9, 0.95), weight decay 1e-3 on linear and
# attention weights only, 1000 warm-up steps. Its noise network has the reference's 8,965,895
# parameters (`udit params --config configs/reference/dp_transformer_lift_lowdim.yaml`).
seed_everything: 0
trainer:
  max_steps: 100000
  default_root_dir: runs/reference_dp_transformer_lift_lowdim
  check_val_every_n_epoch: 50
  log_every_n_steps: 10
  num_sanity_val_steps: 0
model:
  backbone: transformer
  width: 256
  backbone_kwargs:
    n_layer: 8
    n_head: 4
    p_drop_emb: 0.0
    p_drop_attn: 0.3
    causal_attn: true
  obs_encoder: identity
  horizon: 10
  n_obs_steps: 2
  n_action_steps: 8
  num_train_timesteps: 100
  beta_schedule: squaredcos_cap_v2
  sampler: ddpm
  num_inference_steps: 100
  lr: 0.0001
  weight_decay: 0.001
  betas: [0.9, 0.95]
  warmup_steps: 1000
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
