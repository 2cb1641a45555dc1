# Does the sampled-action error predict rollout success (issue 37)? U-DiT, DiT and DP-U (configs/cpu,
# 2.78M parameters each) on the quickstart's recipe (Lift, 100 scripted demos, 1000 steps, lr 1e-3),
# which climbs from 0 to about 1.0 success inside its budget, so that the checkpoints it passes
# through differ. Every 10 epochs (100 steps) one validation measures the denoising loss and the
# sampled-action error (8 seeded windows, 4 chunks each) and a rollout of 10 episodes measures
# success, at the same step: each measurement has its own rollout. Fixed on 2026-12-24, before any
# run of it started.
#   udit grid configs/grid/action_signal.yaml --jobs 2
#   udit grid report configs/grid/action_signal.yaml     # with signals.csv: Spearman's rho per method
# The protocol is the cheapest the grid allows (the best checkpoint over 10 episodes): the study is
# the in-training records (val_action.jsonl, rollouts.jsonl), not a score.
name: action_signal
base: ../udit.yaml
flags: [--rollout.every_n_epochs, "10", --trainer.check_val_every_n_epoch, "10", --val_action.every_n_validations,
        "1", --rollout.n_videos, "0", --best_checkpoints.save_top_k, "1"]
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
    unet: [--config, ../cpu/dp_unet.yaml]
seeds: [0]
protocol: {episodes: 10, seed_blocks: 1, top_k: 1, last: false, n_workers: 2}
