# The study's backbone table (issue 12): U-DiT against the baselines at U-DiT's 2.78M parameters
# (configs/cpu/): U-DiT, DiT, DP-U (unet), DP-T (transformer) and ACT, on the benchmark the pilot
# chose (configs/grid/pilot.yaml, docs/results.md): Lift from 10 demonstrations, low-dim, horizon 16.
#   udit grid configs/grid/backbones.yaml --jobs 2
#
# Every method gets the same tuning budget, fixed before any result of this grid was seen: learning
# rate {1e-3, 3e-4} x training length {1000, 2000 steps} (each with its own cosine schedule), at seed
# 0. Each method's pick (its highest top-3 score at seed 0; ties keep the first listed, the cheaper
# and the default) then runs seeds 1 and 2; the page reports the pick over seeds 0, 1 and 2. That
# seed 0 both picks and is reported inflates every method's number by the same 4-way choice.
# 10 demos give 2 steps an epoch. Rollouts of 10 episodes rank the checkpoints, 4 a run whatever its
# length (every 250 steps of 1000, every 500 of 2000: in-training episodes cost as much as the
# training itself on this CPU); last.ckpt every 250 steps (a killed run loses at most that),
# validation every 50.
# The GPU form, at the paper's sizes: configs/grid/paper/backbones.yaml.
name: backbones
base: ../udit.yaml
flags: [--data.n_demos, "10", --rollout.n_videos, "0", --checkpoint.every_n_epochs, "125",
        --trainer.check_val_every_n_epoch, "25"]
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
    unet: [--config, ../cpu/dp_unet.yaml]
    transformer: [--config, ../cpu/dp_transformer.yaml]
    act: [--config, ../cpu/act.yaml]
  lr:
    lr0.001: [--model.lr, "0.001"]
    lr0.0003: [--model.lr, "0.0003"]
  steps:
    k1: [--trainer.max_steps, "1000", --rollout.every_n_epochs, "125"]
    k2: [--trainer.max_steps, "2000", --rollout.every_n_epochs, "250"]
tune: {axes: [lr, steps], seed: 0}
seeds: [0, 1, 2]
# The best 3 checkpoints by in-training rollout success and the last, each over 50 fresh episodes
# (seeds 200000 on, never the rollouts' 100000 on); a run's score is the mean of its top 3.
protocol: {episodes: 50, seed_blocks: 1, top_k: 3, n_workers: 2}
