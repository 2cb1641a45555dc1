# The paper's data-scaling study on its two-camera image setting (GPU): U-DiT and DiT on 10 and 50
# demonstrations (56 collected, so 50 remain after the validation split).
# On SLURM: udit grid configs/grid/paper/data_scaling.yaml --executor slurm --partition <p>
name: paper_data_scaling
base: ../../paper/udit.yaml
flags: [--data.demo_episodes, "56"]
axes:
  backbone:
    udit: []
    dit: [--config, ../../paper/dit.yaml]
  demos:
    d10: [--data.n_demos, "10"]
    d50: [--data.n_demos, "50"]
seeds: [0, 1, 2]
protocol: {episodes: 100, seed_blocks: 3, top_k: 3, n_workers: 8}
