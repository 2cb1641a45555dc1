# U-DiT against the baselines on a CPU, each at U-DiT's 2.78M parameters (configs/cpu/): U-DiT, DiT,
# DP-U (unet), DP-T (transformer) and ACT on the default low-dim Lift data. 5 cells x 3 seeds.
# The GPU form, at the paper's sizes: configs/grid/paper/backbones.yaml.
name: backbones
base: ../udit.yaml
axes:
  backbone:
    udit: [--config, ../cpu/udit.yaml]
    dit: [--config, ../cpu/dit.yaml]
    unet: [--config, ../cpu/dp_unet.yaml]
    transformer: [--config, ../cpu/dp_transformer.yaml]
    act: [--config, ../cpu/act.yaml]
seeds: [0, 1, 2]
protocol: {episodes: 50, seed_blocks: 2, top_k: 3, n_workers: 2}
