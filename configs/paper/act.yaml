# The paper's ACT baseline (GPU-sized): the action-chunking transformer (ACT's 512-wide, 8-head,
# 3200 feed-forward transformer with 4 encoder layers; one decoder layer, which is all ACT's released
# code used of its 7; no CVAE latent, as the paper ran it; lr 1e-5, weight decay 1e-4; temporal
# ensembling with m = 0.01) on the same two-camera data, encoders and 32-step chunk as
# configs/paper/udit.yaml. It is a second policy type, so the model section names its class.
seed_everything: 0
trainer:
  max_epochs: 1500
  max_steps: -1
  precision: bf16-mixed
  default_root_dir: runs/paper_act
  check_val_every_n_epoch: 50
  log_every_n_steps: 50
  num_sanity_val_steps: 0
model:
  class_path: udit.ACTPolicy
  init_args:
    width: 512
    n_heads: 8
    ff_dim: 3200
    enc_layers: 4
    dec_layers: 1
    dropout: 0.1
    temporal_ensemble: 0.01
    obs_encoder: resnet18
    obs_feature_dim: 64
    obs_encoder_kwargs:
      crop: 76
      num_keypoints: 32
    horizon: 32
    n_obs_steps: 2
    n_action_steps: 8
    lr: 1.0e-05
    weight_decay: 0.0001
    betas: [0.9, 0.999]
    warmup_steps: 500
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
