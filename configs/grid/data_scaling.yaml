# The study's data-scaling table (issue 12): U-DiT against DiT trained on 10 and on 100 scripted Lift
# demonstrations, where the paper reports U-DiT ahead of DiT with 10.
#   udit grid configs/grid/data_scaling.yaml --jobs 2
# One recipe for both, fixed before any result of this grid was seen: the pilot's lr 1e-3, 2000 steps.
# With 10 demos these are exactly runs of the backbone table (the same 100-demo file, flags and
# seeds): `reuse` links the ones it has finished instead of training them again. 100 training demos
# need 112 collected (the 10% validation split takes the rest).
# Rollouts (10 episodes) rank the checkpoints: with 10 demos every 250 epochs of 2 steps (500 steps,
# 4 a run); with 100 every 36 epochs of 11 steps (396 steps, 5 a run: the ~14 steps an epoch this
# comment first guessed were wrong, and the flag was left as it was fixed before the results).
# The GPU form: configs/grid/paper/data_scaling.yaml.
name: data_scaling
base: ../udit.yaml
flags: [--trainer.max_steps, "2000", --rollout.n_videos, "0"]
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
  demos:
    d10: [--data.n_demos, "10", --rollout.every_n_epochs, "250", --checkpoint.every_n_epochs, "125",
          --trainer.check_val_every_n_epoch, "25"]
    d100: [--data.demo_episodes, "112", --data.n_demos, "100", --rollout.every_n_epochs, "36"]
seeds: [0, 1, 2]
reuse: [backbones.yaml]
protocol: {episodes: 50, seed_blocks: 1, top_k: 3, n_workers: 2}
