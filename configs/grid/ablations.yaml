# The study's ablation table (issue 12): U-DiT with each of the paper's ablations (cross-attention
# conditioning, a symmetric decoder, a causal mask) and FiLM conditioning as an extra (not one of the
# paper's: it is DP-U's way of conditioning), on the pilot's benchmark, Lift from 10 demonstrations;
# and the full model against the causal mask on Stack, the multi-stage task where the paper says the
# causal mask hurts most.
#   udit grid configs/grid/ablations.yaml --jobs 2      (--cells lift_d10 or --cells stack: one table)
# Every variant trains at the one recipe fixed before any result of this grid was seen, the one the
# pilot used: lr 1e-3, 2000 steps (the backbone table sweeps lr and length per method; these are one
# method's variants, as the paper trains them). Rollouts (10 episodes) every ~500 steps rank the
# checkpoints, 4 a run: Lift every 250 epochs of 2 steps (last.ckpt every 250 steps), Stack every 17
# epochs of 30 steps.
# The full model on Lift is exactly the backbone table's U-DiT at lr 1e-3 and 2000 steps (the same
# flags and seeds): `reuse` links the runs of it that grid has finished instead of training them again.
# The GPU form, on the paper's two-camera setting: configs/grid/paper/ablations.yaml.
name: ablations
base: ../udit.yaml
flags: [--trainer.max_steps, "2000", --rollout.n_videos, "0"]
axes:
  task:
    lift_d10: [--data.n_demos, "10", --rollout.every_n_epochs, "250", --checkpoint.every_n_epochs, "125",
               --trainer.check_val_every_n_epoch, "25"]
    stack: [--data.demo_task, Stack, --rollout.every_n_epochs, "17"]
  variant:
    adaln: []                                  # U-DiT as the paper builds it
    cross_attn: [--model.block=cross_attn]     # the paper's ablations
    symmetric: [--model.decoder=symmetric]
    causal: [--model.mask=causal]
    film_extra: [--model.block=film]           # extra
cells:
  - {task: lift_d10, variant: adaln}
  - {task: lift_d10, variant: cross_attn}
  - {task: lift_d10, variant: symmetric}
  - {task: lift_d10, variant: causal}
  - {task: lift_d10, variant: film_extra}
  - {task: stack, variant: adaln}
  - {task: stack, variant: causal}
seeds: [0, 1, 2]
reuse: [backbones.yaml]
# The best 3 checkpoints by in-training rollout success and the last, each over 50 fresh episodes
# (seeds 200000 on, never the rollouts' 100000 on); a run's score is the mean of its top 3.
protocol: {episodes: 50, seed_blocks: 1, top_k: 3, n_workers: 2}
