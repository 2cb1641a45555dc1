# The shared settings of configs/robomimic/*_low_dim.yaml: configs/udit.yaml's U-DiT network trained on
# one of robomimic's published low-dim datasets with the settings Diffusion Policy used for them (its
# config/task/{lift,can,square}_lowdim.yaml and train_diffusion_unet_lowdim_workspace.yaml):
#   observations  object, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos (the base's keys; 19
#                 numbers per step on Lift, 23 on Can and Square)
#   chunk         horizon 16 from 2 observation steps, 8 actions executed (the base's)
#   optimiser     AdamW, lr 1e-4, betas (0.95, 0.999), weight decay 1e-6, 500 warm-up steps, then
#                 cosine; batch 256; EMA power 0.75 up to 0.9999 (batch, betas, decay, EMA: the base's)
#   schedule      5000 epochs; a checkpoint and a rollout of 50 episodes (seeds 100000 on) every 50
#                 epochs, of up to 400 steps (500 for mh, set there); the best 5 checkpoints kept
# Where udit differs: Diffusion Policy validates on a random 2% of the demos and also rolls out 6
# episodes from training-demo states; udit validates on the file's mask/valid (robomimic's 10%) and
# rolls out from seeds only; it samples with the base's DDIM in 10 steps where Diffusion Policy
# sampled with DDPM in 100 (--model.sampler ddpm --model.num_inference_steps 100 for theirs).
# The network is the base's CPU-sized U-DiT (2.78M parameters); add
# --model.width 256 --model.depth "[2, 2, 3]" --model.head_dim 64 for the paper's 94.6M.
# Not a run of its own: its data.path is a placeholder that each config beside it replaces.
base: ../udit.yaml
trainer:
  max_epochs: 5000
  max_steps: -1
model:
  lr: 0.0001
  warmup_steps: 500
data:
  path: ~/robomimic/TASK/DATASET_TYPE/low_dim_v15.hdf5
checkpoint:
  every_n_epochs: 50
best_checkpoints:
  save_top_k: 5
rollout:
  n_episodes: 50
  max_steps: 400
  n_videos: 4
