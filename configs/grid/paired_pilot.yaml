# The pilot of the one comparison designed to decide (issue 35, part 3): U-DiT, DiT and DP-U at the
# paper's shape, horizon 32 (U-DiT's stages 32 / 16 / 8) with every demo step a window's present
# (--data.pad_after horizon), on PickPlaceCan, whose scripted demonstrations (~116 steps) hold a
# 32-step chunk many times over; at U-DiT's 2.78M parameters (configs/cpu/); one seed each.
#   udit grid configs/grid/paired_pilot.yaml --jobs 2
# What it must show before the comparison is run: that the task is off floor and ceiling for all three
# at this budget, and that the in-training success curves flatten inside it. Fixed on 2026-12-23,
# before any run of it started:
# - one recipe for all three: lr 1e-3 (every method's pick in the backbone table), 4000 steps with
#   its own cosine schedule (twice the table's longer budget: at horizon 16 the pilot's Can runs were
#   still rising at 2000);
# - 90 training demos give 41 steps an epoch: in-training rollouts of 10 episodes every 12 epochs
#   (492 steps) rank 9 checkpoints a run (8 on the way and the last);
# - the 3 best by those rollouts and the last, each over 50 fresh episodes (seeds 200000 on), the
#   same 50 start states for every method, so that the comparison can pair them.
name: paired_pilot
base: ../udit.yaml
flags: [--data.demo_task, PickPlaceCan, --model.horizon, "32", --data.pad_after, horizon, --model.lr, "0.001",
        --trainer.max_steps, "4000", --rollout.every_n_epochs, "12", --rollout.n_videos, "0"]
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
    unet: [--config, ../cpu/dp_unet.yaml]
seeds: [0]
protocol: {episodes: 50, seed_blocks: 1, top_k: 3, n_workers: 2}
