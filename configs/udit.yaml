# The embedded default: U-DiT on Lift, low-dim observations, scripted demonstrations that udit
# collects itself on first use (data/lift_scripted_100.hdf5). Sized to learn in minutes on a laptop
# CPU; the values equal the CLI defaults, so `udit fit` with no --config trains the same run.
# It is also the base of every other config here: each of those names it (`base:`) and holds only
# what it changes; `udit fit --config X --print_config` shows the merged result.
seed_everything: 0
trainer:
  max_steps: 1000         # with lr 1e-3: 1.00 over 50 udit eval episodes (lr 3e-4 needed 2000 for 0.98)
  default_root_dir: runs/udit_lift   # each run gets runs/udit_lift/version_N
  check_val_every_n_epoch: 10
  log_every_n_steps: 10
  num_sanity_val_steps: 0
model:
  backbone: udit
  block: adaln             # cross_attn: the paper's conditioning ablation; film: an extra (DP-U's conditioning)
  mask: bidirectional      # causal: the attention-mask ablation
  decoder: asymmetric      # symmetric: the decoder ablation
  width: 64                # stage widths 64 / 128 / 256
  depth: [1, 1, 1]         # DiT blocks per stage
  head_dim: 32
  obs_encoder: mlp
  obs_feature_dim: 64
  # The paper predicts a 32-step chunk (stages 32 / 16 / 8: --model.horizon 32). The scripted Lift
  # demos are ~34 steps long, and on a 2-core CPU a 16-step chunk (stages 16 / 8 / 4) learns in
  # half the steps, so the CPU default uses 16, as Diffusion Policy does.
  horizon: 16
  n_obs_steps: 2
  n_action_steps: 8
  num_train_timesteps: 100
  sampler: ddim
  num_inference_steps: 10
  lr: 0.001
  weight_decay: 1.0e-06
  warmup_steps: 200
data:
  path: null               # null: scripted demos; or a robomimic HDF5 file of your own
  obs_keys: [object, robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
  n_demos: null            # the data-scaling study: e.g. 10
  batch_size: 256
  demo_task: Lift
  demo_episodes: 100
  demo_workers: 2          # processes collecting them (0: this one; the same file either way)
  action_space: delta      # absolute | absolute_6d: the controller's absolute goal pose (configs/udit_absolute.yaml)
ema:
  power: 0.75
  max_decay: 0.9999
checkpoint:
  every_n_epochs: 5        # last.ckpt and the newest epochNNNN-stepNNNNNN.ckpt, every 5 epochs and at the end
  save_top_k: 1
  save_last: true
  save_on_train_epoch_end: true
best_checkpoints:
  save_top_k: 3            # best-...-successX.XX.ckpt: the 3 highest rollout/success_rate, kept beside last.ckpt
rollout:
  every_n_epochs: 50
  n_episodes: 10
  n_workers: 0             # N: episodes run in N worker processes (same outcomes for any N)
  n_envs: 1                # N: N environments in lockstep in the trainer, one policy call for all (or n_workers)
  n_videos: 2              # mp4s in <run>/videos, and in the wandb run
  video_fps: 10            # real time, a frame every 2nd step of the 20 Hz task (rendering is most of a filmed episode)
wandb:
  mode: auto               # online when logged in and reachable, else offline
  project: udit
