# The paper's ablation table on its two-camera image setting (configs/paper/udit.yaml; GPU-sized),
# with FiLM as an extra variant. On SLURM:
#   udit grid configs/grid/paper/ablations.yaml --executor slurm --partition <p> --gpus 1 --cpus 10
# The paper's protocol: every kept checkpoint over 3 blocks of 100 episodes, the mean of the top 3.
name: paper_ablations
base: ../../paper/udit.yaml
axes:
  variant:
    adaln: []
    cross_attn: [--model.block=cross_attn]
    symmetric: [--model.decoder=symmetric]
    causal: [--model.mask=causal]
    film_extra: [--model.block=film]
seeds: [0, 1, 2]
protocol: {episodes: 100, seed_blocks: 3, top_k: 3, n_workers: 8}
