# The layout of docs/results.md (udit.training.publish reads it; nothing here runs). Rewrite the
# page from the committed CSVs with: udit grid report --publish docs/results.md
title: "udit's study: the paper's comparisons in simulation, on a 2-core CPU"
intro: |
  The U-DiT paper's evidence is RLBench and a real arm, neither of which runs here. This page is
  udit's own evidence: robosuite tasks with udit's scripted demonstrations, low-dim observations,
  the 2.78M-parameter policies of `configs/cpu/`, and the paper's protocol (each kept checkpoint
  evaluated on episodes the training never chose it by, a run scored by the mean of its top 3,
  3 training seeds per cell). Every number below is made from the CSVs in
  [`docs/results/`](results/) by `udit grid report --publish docs/results.md`, and each table names
  the grid file that reruns it. The paper's numbers beside them come from another benchmark (RLBench
  from two cameras, or a real arm, at 93M parameters); they are there for the ordering, not to be
  matched. [`paper.csv`](results/paper.csv) lists every number the paper reports, with its line.
sections:
  - grid: pilot
    title: "Pilot: which task separates the methods"
    top_k: 1
    seeds: 1
    text: |
      `udit grid configs/grid/pilot.yaml --jobs 2`: U-DiT and DP-U (the two ends of the paper's
      ordering at matched parameters) on each scripted task, low-dim, horizon 16, one seed, one
      budget of 2000 steps at the default recipe (lr 1e-3, batch 256), the best checkpoint (by
      in-training rollouts every ~500 steps) and the last each scored over 50 episodes. A task
      that both methods solve, or neither, cannot show an ordering.
