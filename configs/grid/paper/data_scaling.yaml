# The paper's data-scaling study on its two-camera image setting (GPU): U-DiT and DiT on 10 and 50
# demonstrations (the base collects 56: 50 for training, 6 for validation).
# On SLURM: udit grid configs/grid/paper/data_scaling.yaml --executor slurm --partition <p>
name: paper_data_scaling
base: ../../paper/udit.yaml
axes:
  backbone:
    udit: []
    dit: [--config, ../../paper/dit.yaml]
  demos:
    d10: [--data.n_demos, "10"]
    d50: [--data.n_demos, "50"]
seeds: [0, 1, 2]
protocol: {episodes: 100, seed_blocks: 3, top_k: 3, n_workers: 8}
