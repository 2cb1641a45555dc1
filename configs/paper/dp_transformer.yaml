# The paper's DP-T baseline (GPU-sized): Diffusion Policy's transformer at its own image settings
# (8 layers, 4 heads, width 256, attention dropout 0.3, causal masks, weight decay 1e-3 on linear and
# attention weights, betas 0.9 / 0.95), trained twice as long (3000 epochs) as the paper did, since
# it is slower to converge. Same data, encoders and chunk as configs/paper/udit.yaml.
seed_everything: 0
trainer:
  max_epochs: 3000
  max_steps: -1
  precision: bf16-mixed
  default_root_dir: runs/paper_dp_transformer
  check_val_every_n_epoch: 50
  log_every_n_steps: 50
  num_sanity_val_steps: 0
model:
  backbone: transformer
  width: 256
  backbone_kwargs:
    n_layer: 8
    n_head: 4
    p_drop_emb: 0.0
    p_drop_attn: 0.3
  obs_encoder: resnet18
  obs_feature_dim: 64
  obs_encoder_kwargs:
    crop: 76
    num_keypoints: 32
  horizon: 32
  n_obs_steps: 2
  n_action_steps: 8
  num_train_timesteps: 100
  sampler: ddim
  num_inference_steps: 10
  lr: 0.0001
  weight_decay: 0.001
  betas: [0.9, 0.95]
  warmup_steps: 1000
data:
  path: null
  obs_keys: [agentview_image, robot0_eye_in_hand_image, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  batch_size: 64
  num_workers: 8
  demo_task: Lift
  demo_episodes: 50
  demo_cameras: [agentview, robot0_eye_in_hand]
  demo_image_size: 84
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
  n_workers: 8
  n_videos: 4
wandb:
  mode: auto
  project: udit
