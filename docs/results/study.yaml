# The layout of docs/results.md (udit.study.publish reads it; nothing here runs). Rewrite the
# page from the committed CSVs with: udit grid report --publish docs/results.md
title: "udit's study: the paper's comparisons in simulation, on a 2-core CPU"
intro: |
  **In one minute.** udit retrained the paper's comparisons at 1/33 of its size (2.78M-parameter
  policies, low-dim observations, 10 scripted demonstrations) on robosuite's Lift and Stack, 3
  training seeds a cell and 50 fresh episodes per scored checkpoint, on a 2-core CPU. Supported:
  U-DiT far above DP-T and ACT (which have not learned Lift at this budget), and the full model
  above cross-attention conditioning. Contradicted: none of the paper's claims. Ruled out at the
  paper's size (no verdict on the sign, but the interval excludes the paper's margin): U-DiT's lead
  over DiT (the interval ends at +0.028, below the paper's +0.06), the causal mask's cost on the
  two-stage Stack (at most +0.05, against the paper's +0.20), and U-DiT's robustness to light
  (it loses as much as DP-U in weak light and more in darkness; one seed). Undecided: U-DiT
  against DP-U, and the symmetric decoder. Not tested: RLBench, the real arm, cameras at the
  paper's scale, the paper's horizon at 3 seeds: the paired comparison designed for it (the last
  section) did not fit this CPU's 16-hour budget, and its one-seed pilot did not finish inside it.

  The U-DiT paper's evidence is RLBench and a real arm, neither of which runs here. This page is
  udit's own evidence: robosuite tasks with udit's scripted demonstrations, low-dim observations,
  the 2.78M-parameter policies of `configs/cpu/`, and udit's protocol, which is not the paper's.
  udit keeps each run's 3 best checkpoints by in-training rollouts of 10 episodes and its last,
  scores each on 50 fresh episodes the rollouts never saw, and scores the run by the mean of the
  3 the rollouts ranked highest (3 training seeds per cell): the scores measure and do not pick.
  The paper scores every checkpoint (about 30 a run) on 100 episodes and averages the top 3 by
  those same scores, which pick and measure at once and so read high. Each table shows the paper's
  rule beside udit's, over the checkpoints udit kept (`paper's rule`). With 4 or 5 rollouts a run,
  the kept checkpoints are the run's last three rollout steps in 25 of 30 backbone runs and 17 of
  21 ablation runs (counted from the committed CSVs): at this budget a score measures how far a
  method has come by the end of its steps, not its best.

  **How to read the verdicts.** `undecided` means the 95% interval holds zero, not that nothing
  was learned: where the paper gives a margin, the claims table says whether the interval holds it
  or rules it out. U-DiT − DiT is at most +0.028 here, which excludes the paper's 6-point lead on
  RLBench; Stack's full model − causal mask, [-0.25, +0.05], excludes the paper's 20-point cost of
  the mask. The claims table holds only orderings the paper claims (U-DiT above each baseline, the
  full model above each ablation, U-DiT above DP-U under perturbation); the other orderings read
  from the same runs are in a table of their own. At horizon 16 the CPU U-DiT's stages are 16, 8
  and 4 steps, not the paper's 32, 16 and 8; only the one-seed `h32_padded` cells, and the unfinished
  pilot of the last section, test the paper's shape. Every method's best setting sits at the
  edge of the tuning sweep (lr 1e-3, 2000 steps), and DP-T and ACT have not learned Lift at that
  budget: every comparison here is at this budget.

  Every number below is made from the CSVs in
  [`docs/results/`](results/) by `udit grid report --publish docs/results.md`, and each table names
  the grid file that reruns it. The paper's numbers beside them come from another benchmark (RLBench
  from two cameras, or a real arm, at 93M parameters); they are there for the ordering, not to be
  matched. [`paper.csv`](results/paper.csv) lists every number the paper reports, with its line.

  **Rerunning a cell.** On a fresh clone, `udit grid GRID --cells CELL --jobs 2` (no `--record`)
  trains and scores the cell's seeds again. On this machine's CPU, torch and thread count (one
  thread a fit, as `--jobs 2` on 2 cores gives), a rerun repeats the published run episode for
  episode: `lift_d10-symmetric` seed 0, rerun from a fresh clone on 2026-12-21, collected the same
  demonstration file bit for bit, logged the same losses, and scored 0.62, 0.88, 0.90 and 0.90 on
  its four checkpoints, as the table does, with every one of the 200 episodes' outcome and length
  the same; and the whole `lift_d10-causal` cell (`udit grid configs/grid/ablations.yaml --cells
  lift_d10-causal --jobs 2`, three seeds), rerun from a fresh clone on 2026-12-22, scored 0.800
  [0.767, 0.833] with all 12 checkpoint scores and all 12 in-training rollouts as in the CSVs,
  as did the `lift_d10-cross_attn` cell (0.533 [0.425, 0.642], the worst ablation), rerun the
  same way from another fresh clone on the same day.
  Another CPU, torch build or thread count changes the arithmetic, and a run continued
  from its `last.ckpt` (so far DP-T's seed 1, the symmetric decoder's seeds 1 and 2, and
  `stack-causal` seed 1) draws other random
  numbers from there than an unbroken run would (its checkpoint holds no random generator
  state); those reruns repeat the cell only within its interval. Every run here acted unclipped:
  since 2026-12-24 udit clips each action to its training data's range (`--out_of_range clip`,
  the default of `udit eval` and of the in-training rollouts), which changes an episode only
  where a policy's action leaves the demonstrations' range, so a rerun on today's udit is
  expected to repeat a cell within its interval, and episode for episode only where no action
  left that range.

  **Cost.** The study does not fit the 8 hours of this CPU it was planned for. Its grids
  (robustness aside) hold 72 trainings, 32.4 hours of training minutes summed from the
  CSVs (a run shared between grids once), about 16 hours of wall time two at a time, before
  the evaluations. Each table's `train min` column gives each cell's mean minutes per run.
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

      All 12 runs are scored. At the paper's 32-step chunk both methods fail on Lift: U-DiT
      scores 0.04 at its best checkpoint and 0.00 at its last (the same training as the
      diagnostics' `udit-h32`, shared between the grids), DP-U 0 of 50 at each of its four
      kept checkpoints, and both scored 0 of 10 at each of their four in-training
      rollouts, in two trainings each (the first pair was lost with its machine before it was
      scored). The diagnostics below find why: Diffusion Policy's window padding leaves most of
      each short scripted demo out at horizon 32, and with every step a window's present U-DiT
      at 32 scores as it does at 16. The study runs at horizon 16. Lift with 10
      demonstrations gives the largest gap (U-DiT 0.84 against DP-U's 0.60 at its best
      checkpoint, 0.74 at its last) at the lowest cost (15-18 minutes a run, and short successful
      episodes), so it is the study's benchmark. Picking the task by its largest one-seed lead is a
      winner's curse: over three seeds the lead vanished (U-DiT 0.776 against DP-U 0.769 in
      the backbone table). The pick favoured the paper's ordering, so it makes the null result
      below stronger, not weaker. NutAssemblySquare is at zero for both at this
      budget (no in-training rollout above 0.0; over 50 episodes 0.00 for both at the best
      checkpoint, U-DiT 0.04 and DP-U 0.00 at the last), and Door is at
      the ceiling (U-DiT 1.00, DP-U 0.92 / 0.96): neither can carry an ordering. PickPlaceCan
      (0.62 against 0.50 / 0.64) and Stack (0.84 against 0.88) show none at this budget; Stack
      stays in the ablation table, where the paper's claim is about a two-stage task. With one
      seed the intervals overlap on every task. The in-training rollouts (10 episodes) that
      picked the best checkpoints read 0.1-0.3 higher than the 50 fresh episodes that scored
      them on Lift and PickPlaceCan: picking the best of a few noisy rollouts inflates them,
      which is why the protocol never scores a checkpoint on the seeds that chose it. Training
      minutes are wall time with two fits sharing the two cores (one thread each), and for
      PickPlaceCan, Stack, NutAssemblySquare and Door also beside the test suite, so they are
      upper bounds; the first 8 runs also rendered 2 rollout videos each time, which only their
      minutes show.
  - grid: backbones
    title: "Backbones at matched parameters (Lift, 10 demonstrations)"
    text: |
      `udit grid configs/grid/backbones.yaml --jobs 2`: U-DiT, DiT, DP-U (unet), DP-T
      (transformer) and ACT, each at U-DiT's 2.78M parameters (`configs/cpu/`), on Lift from 10
      scripted demonstrations, low-dim, horizon 16. Each method gets the same tuning sweep, fixed
      before any of its results were seen: learning rate {1e-3, 3e-4} x training length {1000,
      2000 steps}, at seed 0; each method's pick (its best top-3 score at seed 0) then runs seeds
      1 and 2. Seed 0 both picks and is reported, which inflates every method alike. A method's
      cell is its whole sweep and its pick's seeds, rerun with `--cells udit` (or `dit`, `unet`,
      `transformer`, `act`); the study continues on another machine from this table's CSV with
      `--record docs/results/backbones.csv`. Training minutes are wall time with two fits sharing
      the two cores (one thread each) and the evaluations of finished runs beside them, and some
      beside other work too: upper bounds, as in the pilot.

      Tuning at seed 0 (the second table): all five methods scored highest at the
      sweep's longest training (2000 steps) and its higher learning rate (1e-3), at the edge of
      the sweep, so at this budget each is still improving with steps; the diagnostics table's
      4000-step cells measure that for U-DiT and DiT. At seed 0 their picks put U-DiT and DiT
      level (0.79 top-3, 0.84 last checkpoint), DP-U 0.07 below (0.72, 0.82), and the two
      transformer baselines far below: DP-T 0.23 (0.26), and ACT 0.09 (0.10), whose other three
      settings scored 0.04-0.05. DP-T (attention dropout 0.3) and ACT (an L1-regressed chunk)
      have not learned Lift from 10 demonstrations in 2000 steps, so their gap to U-DiT says as much about this budget
      as about the architectures; U-DiT against DiT and DP-U are the comparisons this budget can
      carry. Over the picks' three seeds, U-DiT (0.78), DiT (0.81) and DP-U (0.77) are inside
      one another's intervals: DiT is 0.03 above U-DiT (U-DiT − DiT -0.03, [-0.09, +0.03] over the seeds) and U-DiT
      0.01 above DP-U ([-0.10, +0.11]), so on this benchmark at this budget the paper's U-DiT >
      DiT > DP-U is neither confirmed nor contradicted: the intervals cannot decide it. U-DiT is
      the steadiest of the three (0.76-0.79 over its seeds, 0.84 at every last checkpoint; DiT
      0.79-0.84, DP-U 0.72-0.81). Where DiT leads, the diagnostics table below changes one thing
      at a time (capacity per stage, the paper's horizon 32, twice the steps) to see whether the
      gap moves. Over their three seeds DP-T scores 0.18 (0.23, 0.13, 0.19; last checkpoint
      0.21) and ACT 0.09 (0.09, 0.07, 0.11; last 0.13): U-DiT is 0.59 above DP-T ([0.49, 0.70])
      and 0.68 above ACT ([0.64, 0.73]), DiT 0.62 above DP-T ([0.53, 0.72]): the paper's
      ordering, read with the budget caveat above. Among the baselines the real arm has ACT
      (0.55) above DP-U (0.51) and DP-T (0.49): here DP-U is 0.59 above DP-T ([0.48, 0.69]),
      which agrees, but ACT is 0.68 below DP-U ([-0.78, -0.58]), which disagrees, and 0.09
      below DP-T ([-0.19, +0.01]), which the interval cannot decide; ACT's place is the one
      ordering this table reverses, and it is the method this budget suits least.
      Training minutes follow what else the machine ran more than the method (DP-U's 1000-step
      run took 19.7 minutes beside the test suite, its 2000-step run 6.7), so they are not a
      speed comparison: `benchmarks/` measures that.
    paper: {udit: 0.7375, dit: 0.5625, act: 0.55, unet: 0.5125, transformer: 0.4875}
    paper_note: >-
      the real arm's mean over its 4 tasks, 20 trials each (table 2). On RLBench the paper gives
      only the gaps: U-DiT 6 points above DiT, 10 above DP-U and 17 above DP-T (mean of 12 tasks).
    # Margins: RLBench's gaps for DiT, DP-U and DP-T (mean of 12 tasks); ACT is only on the real arm.
    claims: [[udit, dit, 0.06], [udit, unet, 0.10], [udit, transformer, 0.17], [udit, act, 0.1875]]
    observations: [[dit, unet], [dit, transformer], [dit, act], [act, unet], [act, transformer], [unet, transformer]]
  - grid: ablations
    title: "Ablations of U-DiT (Lift from 10 demonstrations; Stack for the causal mask)"
    text: |
      `udit grid configs/grid/ablations.yaml --jobs 2`: the full model (`adaln`) against the
      paper's three ablations and FiLM conditioning as an extra, at one recipe fixed before the
      results (lr 1e-3, 2000 steps: the pilot's); on Lift the full model's runs are the backbone
      table's U-DiT runs at that recipe, shared (the same training); and the full model against the causal mask on
      Stack, a two-stage task (grasp, then place on the other cube), where the paper finds the
      causal mask costs most (Stack Fruit 50 to 30, Put Block in Cabinet 65 to 50, against no
      change on its single-stage tasks).

      Complete (21 runs): cross-attention
      conditioning scores 0.53 over its three seeds (0.49, 0.54, 0.57; last checkpoint 0.65),
      0.24 below the full model ([0.15, 0.34], the 95% Welch interval over the two cells'
      seeds), which agrees with the paper, where it is also the worst ablation (47.5 against
      73.75). The symmetric decoder scores 0.75 (0.80, 0.68, 0.76; last 0.85), 0.03 below the
      full model. The paper's gap (73.75 against 67.5, 6 points) is well inside what three
      seeds resolve here (the interval is [-0.11, +0.17]), so it cannot be decided. It is
      above cross-attention by 0.21 ([0.09, 0.34]), as in the paper. The causal mask scores
      0.80 on Lift (0.80, 0.81, 0.79; last 0.85), level with the full model (-0.02, [-0.06,
      +0.01]), so the table cannot decide it; the paper too finds no change from the mask on
      its single-stage tasks, and puts its cost on two-stage ones, which the Stack cells test. FiLM (the extra, which the paper does not run: the condition scales
      and shifts each sublayer's output, with no gates) scores 0.57 (0.55, 0.60, 0.55; last
      0.69), 0.21 below the full model ([0.15, 0.26]) and level with cross-attention (+0.04,
      [-0.05, +0.12]). FiLM gets the same condition vector as the full model, so the gain over
      both suggests it lies in how adaLN-Zero applies it (to each sublayer's normalised input,
      with gates that start at zero), not in conditioning on a vector; no run here separates
      the gates from the placement.

      On Stack (two stages; 2000 steps on its file of 100 scripted demonstrations) the full model scores
      0.78 over its three seeds (0.86, 0.77, 0.71; last 0.80), well above the paper's 50 on its
      Stack Fruit task, and the causal mask 0.88 (0.85, 0.93, 0.86; last 0.89). The mask is
      0.10 above the full model, not below it as in the paper (50 to 30), but the interval of
      the full model minus the mask ([-0.25, +0.05]) holds zero: the table cannot decide the
      claim the paper makes most strongly, and what it shows leans against it. Neither cell
      is at the ceiling, so a cost of the paper's size (20 points) would have room to show.

    paper: {lift_d10-adaln: 0.7375, lift_d10-cross_attn: 0.475, lift_d10-symmetric: 0.675,
            lift_d10-causal: 0.65, stack-adaln: 0.50, stack-causal: 0.30}
    paper_note: >-
      the real arm's ablation table, mean over its 4 tasks (its symmetric row prints 67.5 where
      its tasks average 68.75); for the Stack cells, its two-stage Stack Fruit task.
    # Margins: the real arm's ablation table (mean of 4 tasks); the causal mask's on Stack Fruit.
    claims: [[lift_d10-adaln, lift_d10-cross_attn, 0.2625], [lift_d10-adaln, lift_d10-symmetric, 0.0625],
             [lift_d10-adaln, lift_d10-causal, 0.0875], [stack-adaln, stack-causal, 0.20]]
    observations: [[lift_d10-symmetric, lift_d10-cross_attn], [lift_d10-causal, lift_d10-cross_attn]]
  - grid: data_scaling
    title: "Data scaling: U-DiT against DiT from 10 and 100 demonstrations (Lift)"
    text: |
      `udit grid configs/grid/data_scaling.yaml --jobs 2`: U-DiT and DiT from 10 scripted Lift
      demonstrations (the backbone table's runs at lr 1e-3 and 2000 steps, shared) and from 100
      (of 112 collected), at one recipe for both (lr 1e-3, 2000 steps), fixed before the results.

      Complete (12 runs, 6 shared with the backbone table). From 10 demonstrations DiT is 0.03
      above U-DiT (0.81 against 0.78; U-DiT − DiT -0.03, [-0.09, +0.03] over the seeds), where the paper has U-DiT
      ahead (23 against 18 on RLBench): the interval holds zero, so this table cannot decide the
      paper's claim, and what it shows leans the other way. From 100 demonstrations both are at
      the ceiling: U-DiT 0.97 (0.98, 0.97, 0.97; 1.00 at every last checkpoint) and DiT 0.97
      (0.99, 0.94, 0.98; last 1.00, 0.98, 0.98), level (+0.00, [-0.06, +0.07]). Ten times the
      data lifts U-DiT by 0.20 and DiT by 0.16, and leaves no room for an ordering: Lift from 100
      demonstrations, like Door in the pilot, cannot carry one. At the ceiling several
      checkpoints of a run tie at 1.00 in training and the first three to reach it are kept, so
      the top-3 mean there includes earlier ones (0.90-0.98 over 50 episodes at each run's
      earliest kept) and the last checkpoint is the plainer reading. The 100-demo runs took 18-19 minutes for U-DiT and 32-36
      for DiT, two fits at a time with little else beside them; `benchmarks/` measures speed.
    paper: {udit-d10: 0.23, dit-d10: 0.18}
    paper_note: RLBench with 10 demonstrations, mean of 12 tasks (stated in its text; its table's values average 23.07 and 18.3).
    claims: [[udit-d10, dit-d10, 0.05]]
    observations: [[udit-d100, dit-d100]]
  - grid: diagnostics
    title: "Diagnostics: where U-DiT and DiT part, changed one way at a time (Lift, 10 demonstrations)"
    seeds: 1
    text: |
      `udit grid configs/grid/diagnostics.yaml --jobs 2`, fixed before any run of the backbone
      table was evaluated: from the table's recipe (lr 1e-3, 2000 steps; those runs, shared), U-DiT
      with 2 blocks a stage at width 48 (capacity per stage at matched parameters, 2.83M), both at
      the paper's 32-step chunk, and both at 4000 steps (whether a gap closes as the budget grows;
      the curves below). One seed: cells are compared over their 50 episodes (Newcombe), which
      says where to look; the backbone table's 3 seeds remain the verdict.

      `h32_padded` was added on 2026-12-22, after the first horizon-32 runs were seen: the
      pilot's DP-U at horizon 32 scored 0.0 in all four of its in-training rollouts, and
      `udit-h32` 0.0 in its first two. Diffusion Policy's padding (a window may run only
      `n_action_steps - 1` steps past a demo's end) makes only the first 9-14 steps of a 32-37-step
      scripted Lift demo a window's present step at horizon 32, so the policy never trains on
      the rest of the episode as the present. `h32_padded` is h32 with `--data.pad_after
      horizon` (every step a window's present), to test that explanation.

      All 7 new runs are scored. Capacity per stage:
      `udit-deep` (2 blocks a stage at width 48) scores 0.75 over its top 3 checkpoints (0.58,
      0.80, 0.86; last 0.86) against the table's U-DiT at 0.79 (last 0.84), inside one another's
      50-episode intervals: at seed 0, deeper and narrower stages do not lift U-DiT.

      Training length: at 4000 steps (its own cosine schedule) U-DiT scores 0.85 over its top 3
      checkpoints (0.82, 0.86, 0.88; last 0.88) and DiT 0.82 (0.80, 0.78, 0.88; last 0.90), each
      a little above its 2000-step run (0.79, last 0.84, for both). U-DiT − DiT is +0.03
      ([-0.11, +0.18] over the episodes) against 0.00 at 2000 steps: twice the budget lifts both
      alike, by 0.03-0.06, inside the 50-episode intervals, and opens no gap either way. In the
      in-training rollouts (the curves below) DiT first reaches 10 of 10 at 1500 steps and U-DiT
      at 2500, and both stay at 9-10 of 10 after.

      Horizon 32: with Diffusion Policy's padding U-DiT scores 0.01 (0.04, 0.00, 0.00; last
      0.00) and DiT 0.00 (0 of 50 at each of its four kept checkpoints), and both 0 of 10 at
      each in-training rollout, as the pilot's DP-U. With every demo step a window's present
      (`h32_padded`) the same U-DiT scores 0.81 (0.78, 0.80, 0.86; last 0.86), level with its
      16-step run (0.79), and DiT 0.84 (0.82, 0.88, 0.82; last 0.82); U-DiT − DiT is -0.03
      ([-0.18, +0.12]), undecided as at 16. So the failure at horizon 32 was the training
      windows on 32-37-step demos, not the chunk length: at seed 0 the explanation holds, and at
      the paper's horizon, once the windows cover the demos, U-DiT and DiT are as level as at 16.
      On demos several times the chunk long the default padding leaves out only a short tail; the
      GPU-sized grids (`configs/grid/paper/`, horizon 32 on the same short scripted demos) train
      with `pad_after: horizon` for this reason.
    # At the paper's shape (horizon 32, every step a window's present): its RLBench gap over DiT.
    claims: [[udit-h32_padded, dit-h32_padded, 0.06]]
    observations: [[udit-table, dit-table], [udit-h32, dit-h32], [udit-long, dit-long]]
  - grid: robustness
    title: "Robustness: two-camera U-DiT against DP-U under light, distractors, table and camera changes (Lift)"
    top_k: 1
    text: |
      `udit grid configs/grid/robustness.yaml --jobs 2`: U-DiT and DP-U from Lift's two cameras
      (`configs/udit_image.yaml`, `configs/cpu/dp_unet_image.yaml`: CPU-sized camera encoders, one
      recipe for both, fixed before the results), each trained once in the unperturbed scene; every
      condition then scores the same checkpoint (the best by in-training rollouts) over the same 50
      seeds. The conditions are the simulated counterparts of the paper's real-arm tests
      (`udit.sim.perturb`): weak light (0.35 of every light) and darkness (0.12), three distractors
      of random colours and three of the cube's own material (the paper's "similar colours"), a
      re-coloured table (its "changed table background") and cameras moved 2 cm and turned 2
      degrees. `udit eval --perturb ... --contact_sheet` draws each condition's first frame.

      Read at seed 0 (1 of 3 seeds): U-DiT is already 0.28 above DP-U unperturbed (0.70 against
      0.42), so a higher score under a condition is mostly that gap carried over. The paper's
      claim is that U-DiT loses less, so the claims table compares each policy's change from its
      own unperturbed score (the table of changes below). In weak light U-DiT loses 0.04 and DP-U
      0.02; in darkness U-DiT loses 0.42 (0.70 to 0.28) and DP-U 0.24 (0.42 to 0.18): no sign
      here that U-DiT is the more robust, and in darkness it loses more. Neither policy loses
      much to distractors, the re-coloured table or the moved cameras (within their 50-episode
      intervals); unlike the paper's real arm, the changed table defeats neither. One seed; the
      image recipe was set on U-DiT and reused for DP-U, which can only favour U-DiT.
    paper: {udit-normal: 1.0, udit-weak_light: 0.7, udit-dark: 0.1, unet-normal: 1.0, unet-weak_light: 0.3,
            unet-dark: 0.0}
    paper_note: >-
      the real arm's light table (Stack Block and Close Laptop Lid, 5 trials each per lighting level,
      pooled: U-DiT 4/5 + 3/5 in weak light, 0/5 + 1/5 in darkness; DP-U 2/5 + 1/5 and 0/5 + 0/5). Its
      distractor tests report no numbers: comparable in light clutter, U-DiT "slightly better" with
      distractors of similar colour, neither succeeding with the changed table background.
    # The paper's robustness claim is that U-DiT loses less than DP-U: each policy's change from its
    # own normal score is compared (margins: the real arm's light table, U-DiT 1.0 -> 0.7 and 0.1,
    # DP-U 1.0 -> 0.3 and 0.0; no number for distractors).
    relative_to: normal
    claims: [[udit-weak_light, unet-weak_light, 0.4], [udit-dark, unet-dark, 0.1],
             [udit-similar_distractors, unet-similar_distractors]]
  - grid: paired_pilot
    title: "At the paper's shape on a long task: the pilot of a paired comparison, which did not fit the budget (PickPlaceCan)"
    seeds: 1
    text: |
      `udit grid configs/grid/paired_pilot.yaml --jobs 2`, fixed on 2026-12-23 before any run of it
      started: U-DiT, DiT and DP-U at the paper's shape (horizon 32, U-DiT's stages 32, 16 and 8,
      every demo step a window's present) on PickPlaceCan, whose scripted demonstrations (about
      116 steps) hold a 32-step chunk several times over; the `configs/cpu/` sizes; one recipe for
      all three (lr 1e-3, 4000 steps on its own cosine schedule); in-training rollouts of 10
      episodes every 492 steps (9 ranked checkpoints a run); the 3 best and the last each over the
      same 50 fresh start states, so that methods pair episode by episode. Its one seed a method
      was to show that the task is off floor and ceiling for all three at this budget before a
      comparison of 5 seeds a method. All of it was to fit in 16 hours of wall time on this 2-core
      CPU, two runs at a time.

      It did not: this is that pilot, unfinished, and the comparison was not run. After 12.4 hours
      of wall time over five sessions (two fits at a time, each resumed from its `last.ckpt`, on a
      CPU shared with the sessions' other work), U-DiT had reached step 1848 of 4000, DiT step 617,
      and DP-U had not started. Its in-training rollouts, with every episode's start seed, outcome
      and length, are in [`results/paired_pilot/`](results/paired_pilot/): U-DiT 1, 2 and 2 of 10
      at steps 492, 984 and 1477; DiT 0 of 10 at step 493. (U-DiT's step-1477 rollout ran again at
      step 1478 after a resume, with the same two successes: the extra batch Lightning trains when
      a run resumes at an epoch's end, its issue #19403, which udit has corrected since; DiT's
      first rollout at 493 is the same step's shift.) So at the paper's shape U-DiT is off the
      floor by step 1000 and far from the ceiling, DiT's 0 of 10 at step 493 is no different from
      U-DiT's 1 of 10 at 492, and of DP-U nothing is known.

      Why it does not fit: a 10-episode rollout of a policy that mostly fails takes 3 to 4 minutes
      here (174 to 241 s when the CPU was not shared; every failed episode runs the 400-step
      budget), and the U-DiT run's first 492 steps took 102 minutes beside DiT's. At that pace one
      4000-step run takes about 14 hours two at a time, the pilot more than 20, and the
      comparison (15 runs, 4 scored checkpoints each) more than 100. A budget cut to fit 16 hours
      (about 2 hours a run, some 500 steps) stops where U-DiT is at 1 of 10. This comparison needs
      a GPU (`configs/grid/paper/`).
