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

      So far (6 of the 10 runs; NutAssemblySquare and Door are still to run): no task is
      saturated or at zero, so each can carry an ordering, but with one seed the intervals overlap
      on every task. Lift with 10 demonstrations gives the largest gap (U-DiT 0.84 against DP-U's
      0.60 at its best checkpoint, 0.74 at its last) at the lowest cost (15-18 minutes a run, and
      short successful episodes); PickPlaceCan (0.62 against 0.50 / 0.64) and Stack (0.84 against
      0.88) show none at this budget. The in-training rollouts (10 episodes) that picked the best
      checkpoints read 0.1-0.3 higher than the 50 fresh episodes that scored them on Lift and
      PickPlaceCan: picking the best of a few noisy rollouts inflates them, which is why the
      protocol never scores a checkpoint on the seeds that chose it. Training minutes are wall
      time with two fits sharing the two cores (one thread each), and for PickPlaceCan and
      Stack also beside the test suite, so they are upper bounds.
