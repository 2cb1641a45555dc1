# The study's robustness table (issue 14): the simulated counterparts of the paper's real-arm
# robustness tests (weak light and darkness, distractors coloured like the task object, a changed
# table), for two-camera U-DiT against DP-U on Lift (configs/udit_image.yaml and
# configs/cpu/dp_unet_image.yaml: CPU-sized camera encoders, the same recipe for both, fixed before
# any result was seen).
#   udit grid configs/grid/robustness.yaml --jobs 2
#
# Each policy trains once, in the unperturbed scene, as the paper's did; the perturb axis only
# evaluates (udit.sim.perturb): every condition scores the same checkpoint, the best by in-training
# rollout success, over the same 50 seeds. The first run collects the 100 camera demonstrations
# (data/lift_scripted_100_84px.hdf5, ~10 minutes); a run starting beside it waits for that file.
# Before trusting a number, look at its scene:
#   udit eval --ckpt_path <run>/checkpoints/last.ckpt --n_episodes 1 --perturb lighting=dark --contact_sheet dark.png
name: robustness
base: ../udit_image.yaml
flags: [--rollout.n_videos, "0", --best_checkpoints.save_top_k, "1"]
axes:
  backbone:
    udit: []
    unet: [--config, ../cpu/dp_unet_image.yaml]
  perturb:
    normal: []
    weak_light: [lighting=weak]
    dark: [lighting=dark]
    distractors: [distractors=3]
    similar_distractors: [distractors=3:similar]
    table: [table=random]
    camera: [camera=small]
seeds: [0, 1, 2]
# The best checkpoint over 50 fresh episodes per condition (seeds 200000 on), at the task's
# 400-step budget. The last checkpoint is not scored: the table is each condition's top-1, and 50
# image episodes take 4-6 minutes of this 2-core CPU, so scoring the last too would double the 42
# evaluations of 3 seeds (about 3.5 hours) to 84.
protocol: {episodes: 50, seed_blocks: 1, top_k: 1, n_workers: 2, last: false}
