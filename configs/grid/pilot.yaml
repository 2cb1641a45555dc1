# The pilot that chose the study's benchmark (issue 12): on Lift every method udit has scored
# 0.94-1.00, so the study needs a task and budget where methods separate. U-DiT and DP-U (the two
# ends of the paper's ordering, both at 2.78M parameters, configs/cpu/) on each scripted task,
# low-dim, horizon 16 (and 32 on Lift with 10 demos), one seed, one fixed budget of 2000 steps at
# the default recipe (lr 1e-3).
# In-training rollouts every ~500 steps (the epoch cadence differs with each dataset's size), the
# best checkpoint and the last each scored over 50 episodes.
#   udit grid configs/grid/pilot.yaml --jobs 2
name: pilot
base: ../udit.yaml
# No rollout videos: rendering a frame on a CPU costs ~5x the step it shows (a 400-step failure took
# ~50 s with video, ~6 s without), and it changes no outcome. The first 8 runs (Lift-10, Can, Stack)
# ran with the default 2 videos a rollout, which only their minutes show.
flags: [--trainer.max_steps, "2000", --best_checkpoints.save_top_k, "1", --rollout.n_videos, "0"]
axes:
  task:
    # 10 of the 100 Lift demos (2 steps an epoch)
    lift_d10: [--data.n_demos, "10", --rollout.every_n_epochs, "250"]
    # the same at the paper's chunk of 32 steps (stages 32 / 16 / 8): fewer windows fit a ~34-step
    # demo, one batch an epoch, so checkpoints and validation every 250 epochs too (every 5 and 10
    # cost more than the training: 2.5 s a step where lift_d10 took 0.45). Changed on 2026-12-21,
    # before either of its runs started: rollouts every 500 steps (4 candidate checkpoints, not 8)
    # and the 3 best kept, so that U-DiT's run is exactly the diagnostics grid's udit-h32 and one
    # training (~80 minutes on this CPU) serves both grids (`reuse`, both ways); the best is scored.
    lift_d10_h32: [--data.n_demos, "10", --model.horizon, "32", --rollout.every_n_epochs, "500",
                   --checkpoint.every_n_epochs, "250", --trainer.check_val_every_n_epoch, "250",
                   --best_checkpoints.save_top_k, "3"]
    # 90 training demos each: 41, 46, 30 and 33 steps an epoch
    can: [--data.demo_task, PickPlaceCan, --rollout.every_n_epochs, "12"]
    square: [--data.demo_task, NutAssemblySquare, --rollout.every_n_epochs, "11"]
    stack: [--data.demo_task, Stack, --rollout.every_n_epochs, "17"]
    door: [--data.demo_task, Door, --rollout.every_n_epochs, "15"]
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    unet: [--config, ../cpu/dp_unet.yaml]
seeds: [0]
reuse: [diagnostics.yaml]
protocol: {episodes: 50, seed_blocks: 1, top_k: 1, n_workers: 2}
