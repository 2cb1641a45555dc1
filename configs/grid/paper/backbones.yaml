# U-DiT against DiT, DP-U (both sizes), DP-T and ACT at the paper's sizes on its two-camera image setting (GPU).
# On SLURM: udit grid configs/grid/paper/backbones.yaml --executor slurm --partition <p>
name: paper_backbones
base: ../../paper/udit.yaml
axes:
  backbone:
    udit: []
    dit: [--config, ../../paper/dit.yaml]
    unet: [--config, ../../paper/dp_unet.yaml]              # 255.6M: Diffusion Policy's simulation size
    unet_93m: [--config, ../../paper/dp_unet_93m.yaml]      # the paper's real-robot size
    transformer: [--config, ../../paper/dp_transformer.yaml]
    act: [--config, ../../paper/act.yaml]
seeds: [0, 1, 2]
protocol: {episodes: 100, seed_blocks: 3, top_k: 3, n_workers: 8}
