# The paper's setting for U-DiT (GPU-sized): two cameras (front `agentview`, wrist
# `robot0_eye_in_hand`, 84 x 84, random 76 x 76 crops) each through its own GroupNorm ResNet-18 with
# 32 spatial-softmax keypoints and a 64-D projection, plus proprioception; a 32-step chunk (stages
# 32 / 16 / 8); 1500 epochs with checkpoints and 50-episode rollouts every 50, the best 3 checkpoints
# by rollout success kept (the paper's protocol; configs/grid/paper/ scores them over 3 x 100 episodes).
# It trains on 50 demonstrations, all of them: 56 are collected and the 10% validation split takes
# the other 6. Actions are the absolute end-effector pose (position, rotation, gripper), as the paper
# controls the arm (it writes the rotation as roll/pitch/yaw; udit's `absolute` uses the
# controller's axis-angle, the same pose).
# The noise network is sized to the paper's ~93M parameters: stage widths 256 / 512 / 1024 with
# 2 / 2 / 3 AdaLN blocks (94.6M; `udit params --config configs/paper/udit.yaml`). DiT and DP-U in
# this folder are matched to it within 3%. Swap the task with --data.demo_task (or --data.path).
# Every demo step is the present of one training window (pad_after: horizon): scripted Lift demos are
# 32-37 steps, and Diffusion Policy's padding would leave all but their first 9-14 steps out at this
# chunk. The CPU study's low-dim U-DiT at horizon 32 scored 0.01 with that padding and 0.81 with this
# (docs/results.md, the diagnostics' h32 cells).
base: ../udit.yaml
trainer:
  max_epochs: 1500
  max_steps: -1
  precision: bf16-mixed
  default_root_dir: runs/paper_udit
  check_val_every_n_epoch: 50
  log_every_n_steps: 50
model:
  width: 256
  depth: [2, 2, 3]
  head_dim: 64
  obs_encoder: resnet18
  obs_encoder_kwargs:
    crop: 76
    num_keypoints: 32
  horizon: 32
  lr: 0.0001
  warmup_steps: 500
data:
  obs_keys: [agentview_image, robot0_eye_in_hand_image, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  batch_size: 64
  num_workers: 8
  demo_episodes: 56        # 50 training demos + 6 validation demos
  action_space: absolute
  demo_cameras: [agentview, robot0_eye_in_hand]
  demo_image_size: 84
  pad_after: horizon
checkpoint:
  every_n_epochs: 50
rollout:
  n_episodes: 50
  n_workers: 8
  n_videos: 4
