# U-DiT on Lift from two cameras (front `agentview` and wrist `robot0_eye_in_hand`) plus
# proprioception, sized for a laptop CPU. Scripted demonstrations with camera images are collected
# on first use (data/lift_scripted_100_84px.hdf5; rendering runs on the CPU through MUJOCO_GL=egl).
#
# CPU sizing, and how it departs from the paper: the paper's per-camera ResNet-18 costs about
# 2.3 s per training step here (batch 64, 76 x 76 crops), so this config uses the registered
# `small_cnn` encoder (four stride-2 GroupNorm conv layers, the same spatial-softmax keypoints
# and linear projection) with 76 x 76 random crops of the 84 x 84 images. For the paper's
# encoder: --model.obs_encoder resnet18.
base: udit.yaml
trainer:
  max_steps: 3000
  default_root_dir: runs/udit_lift_image
model:
  lr: 0.0003               # the recipe this config was measured with (README), not the low-dim default's 1e-3
  obs_encoder: small_cnn
  obs_encoder_kwargs:
    crop: 76
    num_keypoints: 32
data:
  obs_keys: [agentview_image, robot0_eye_in_hand_image, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  batch_size: 64
  demo_cameras: [agentview, robot0_eye_in_hand]
  demo_image_size: 84
rollout:
  every_n_epochs: 20
  max_steps: 200           # failed image episodes cost ~10 s per 100 steps here; eval uses the task's 400
