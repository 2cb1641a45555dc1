# The paper's ablations of U-DiT on a CPU: the default Lift run (configs/udit.yaml, ~5 min on 2 cores)
# with each of the paper's ablations, and FiLM conditioning as an extra variant (not one of the paper's:
# it is DP-U's way of conditioning). 5 cells x 3 seeds; `udit grid configs/grid/ablations.yaml --jobs 2`.
# The GPU form, on the paper's two-camera setting: configs/grid/paper/ablations.yaml.
name: ablations
base: ../udit.yaml
axes:
  variant:
    adaln: []                                  # U-DiT as the paper builds it
    cross_attn: [--model.block=cross_attn]     # the paper's ablations
    symmetric: [--model.decoder=symmetric]
    causal: [--model.mask=causal]
    film_extra: [--model.block=film]           # extra
seeds: [0, 1, 2]
# Every kept checkpoint (the best 3 by in-training rollout success, and the last) over two blocks of
# 50 episodes; a run's score is the mean of its top 3, as the paper reports.
protocol: {episodes: 50, seed_blocks: 2, top_k: 3, n_workers: 2}
