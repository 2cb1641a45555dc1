# The shared settings of configs/robomimic/*_image.yaml: configs/robomimic/low_dim.yaml with the image
# settings Diffusion Policy used (its config/task/{lift,can,square}_image.yaml and
# train_diffusion_unet_hybrid_workspace.yaml, whose camera encoder is robomimic's default image encoder):
#   observations  agentview_image and robot0_eye_in_hand_image (84 x 84) plus robot0_eef_pos,
#                 robot0_eef_quat, robot0_gripper_qpos
#   encoder       per camera a ResNet-18 with GroupNorm, trained from scratch, on random 76 x 76 crops
#                 (centre crops when acting), 32 spatial-softmax keypoints, a 64-D feature (the base's)
#   schedule      3050 epochs, batch 64; the rest as in low_dim.yaml
# Not a run of its own: its data.path is a placeholder that each config beside it replaces.
base: low_dim.yaml
trainer:
  max_epochs: 3050
model:
  obs_encoder: resnet18
  obs_encoder_kwargs:
    crop: 76
    num_keypoints: 32
data:
  path: ~/robomimic/TASK/DATASET_TYPE/image_v15.hdf5
  obs_keys: [agentview_image, robot0_eye_in_hand_image, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  batch_size: 64
