# U-DiT on Lift from two cameras (front `agentview` and wrist `robot0_eye_in_hand`) plus
# proprioception, sized for a laptop CPU. Scripted demonstrations with camera images are collected
# on first use (data/lift_scripted_100_84px.hdf5; rendering runs on the CPU through MUJOCO_GL=egl).
#
# CPU sizing, and how it departs from the paper: the paper's per-camera ResNet-18 costs about
# 2.3 s per training step here (batch 64, 76 x 76 crops), so this config uses the registered
# `small_cnn` encoder (four stride-2 GroupNorm conv layers, the same spatial-softmax keypoints
# and linear projection) with 76 x 76 random crops of the 84 x 84 images. For the paper's
# encoder: --model.obs_encoder resnet18.
seed_everything: 0
trainer:
  max_steps: 3000
  default_root_dir: runs/udit_lift_image
  check_val_every_n_epoch: 10
  log_every_n_steps: 10
  num_sanity_val_steps: 0
model:
  backbone: udit
  block: adaln
  mask: bidirectional
  decoder: asymmetric
  width: 64
  depth: [1, 1, 1]
  head_dim: 32
  obs_encoder: small_cnn
  obs_feature_dim: 64
  obs_encoder_kwargs:
    crop: 76
    num_keypoints: 32
  horizon: 16
  n_obs_steps: 2
  n_action_steps: 8
  sampler: ddim
  num_inference_steps: 10
  lr: 0.0003
  warmup_steps: 200
data:
  path: null
  obs_keys: [agentview_image, robot0_eye_in_hand_image, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  batch_size: 64
  demo_task: Lift
  demo_episodes: 100
  demo_cameras: [agentview, robot0_eye_in_hand]
  demo_image_size: 84
checkpoint:
  every_n_epochs: 5
  save_top_k: 1
  save_last: true
  save_on_train_epoch_end: true
rollout:
  every_n_epochs: 20
  n_episodes: 10
  max_steps: 200
wandb:
  mode: auto
  project: udit
