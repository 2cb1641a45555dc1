# Why U-DiT loses where it does (issue 12): the backbone table's U-DiT and DiT, changed one way at a
# time, so that a gap is measured instead of explained away. Fixed on 2026-12-20, before any run of
# the backbone table was evaluated (a first attempt, lost with its machine, had shown in-training
# rollouts of DiT level with U-DiT's at seed 0; nothing else of it was seen).
#   udit grid configs/grid/diagnostics.yaml --jobs 2
# Every cell starts from the table's lr 1e-3 at 2000 steps on Lift from 10 demonstrations, horizon 16:
# - table: that run itself, for both (the backbone table's runs at seed 0: `reuse` links them);
# - deep: capacity per stage: U-DiT with 2 blocks a stage at width 48 (stages 48 / 96 / 192, head
#   dim 16; 2,828,695 parameters, +1.7%) against its 1 block at width 64;
# - h32: the paper's 32-step chunk (U-DiT's stages 32 / 16 / 8), for both; U-DiT's run is also the
#   pilot's lift_d10_h32-udit (the same training: `reuse`, both ways);
# - long: 4000 steps (twice the table's longer budget, its own cosine schedule), for both, rolled out
#   every 500 steps as the table is: whether the gap closes as the budget grows (success_vs_step).
# One seed, 50 fresh episodes per kept checkpoint: two cells are compared by Newcombe's interval over
# their episodes, which holds no variation between trainings, so a diagnosis here says where to
# look, and the table's 3 seeds remain the verdict.
# Rollouts (10 episodes) every 500 steps rank the checkpoints; h32 trains one batch an epoch, so its
# rollouts, checkpoints and validation are counted in those epochs, and it validates every 250 steps
# where the others do every 50 (the pilot found validation at 32 steps costlier than the training):
# no outcome depends on it, but h32's training minutes are not comparable with the other cells'.
# - h32_padded (added on 2026-12-22, after the fixed cells were seen): h32 with --data.pad_after
#   horizon. At horizon 32, Diffusion Policy's padding makes only the first 9-14 steps of a 32-37-step
#   scripted Lift demo a window's present step; the pilot's DP-U h32 run scored 0.0 in all four
#   in-training rollouts and udit-h32 0.0 in its first two. This cell tests that explanation: every
#   step is a window's present (~340 windows, 2 batches an epoch, so its epochs count as table's).
name: diagnostics
base: ../udit.yaml
flags: [--data.n_demos, "10", --rollout.n_videos, "0", --model.lr, "0.001"]
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
  change:
    table: [--trainer.max_steps, "2000", --rollout.every_n_epochs, "250", --checkpoint.every_n_epochs, "125",
            --trainer.check_val_every_n_epoch, "25"]
    deep: [--model.depth, "[2, 2, 2]", --model.width, "48", --model.head_dim, "16",
           --trainer.max_steps, "2000", --rollout.every_n_epochs, "250", --checkpoint.every_n_epochs, "125",
           --trainer.check_val_every_n_epoch, "25"]
    h32: [--model.horizon, "32", --trainer.max_steps, "2000", --rollout.every_n_epochs, "500",
          --checkpoint.every_n_epochs, "250", --trainer.check_val_every_n_epoch, "250"]
    h32_padded: [--model.horizon, "32", --data.pad_after, horizon, --trainer.max_steps, "2000",
                 --rollout.every_n_epochs, "250", --checkpoint.every_n_epochs, "125",
                 --trainer.check_val_every_n_epoch, "125"]
    long: [--trainer.max_steps, "4000", --rollout.every_n_epochs, "250", --checkpoint.every_n_epochs, "125",
           --trainer.check_val_every_n_epoch, "25"]
cells:
  - {backbone: udit, change: table}
  - {backbone: dit, change: table}
  - {backbone: udit, change: deep}
  - {backbone: udit, change: h32}
  - {backbone: dit, change: h32}
  - {backbone: udit, change: long}
  - {backbone: dit, change: long}
  - {backbone: udit, change: h32_padded}
  - {backbone: dit, change: h32_padded}
seeds: [0]
reuse: [backbones.yaml, pilot.yaml]
protocol: {episodes: 50, seed_blocks: 1, top_k: 3, n_workers: 2}
