# Data scaling on a CPU: U-DiT and DiT trained on 10, 50 and 100 scripted Lift demonstrations.
# 112 are collected so that 100 remain for training after the 10% validation split. 6 cells x 3 seeds.
# The GPU form: configs/grid/paper/data_scaling.yaml.
name: data_scaling
base: ../udit.yaml
flags: [--data.demo_episodes, "112"]
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
  demos:
    d10: [--data.n_demos, "10"]
    d50: [--data.n_demos, "50"]
    d100: [--data.n_demos, "100"]
seeds: [0, 1, 2]
protocol: {episodes: 50, seed_blocks: 2, top_k: 3, n_workers: 2}
