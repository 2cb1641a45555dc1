# The paper's DP-U baseline (GPU-sized): Diffusion Policy's 1-D conditional U-Net scaled to ~93M
# parameters (widths 304 / 608 / 1216, two residual blocks per level, with Diffusion Policy's image-setting 128-D step embedding:
# 93.0M; its own image setting, 512 / 1024 / 2048, is 255.6M), on the same data, encoders, chunk
# and schedule as configs/paper/udit.yaml.
base: udit.yaml
trainer:
  default_root_dir: runs/paper_dp_unet
model:
  backbone: unet
  width: 304
  depth: [2, 2, 2]
  head_dim: 32
  backbone_kwargs:
    step_dim: 128
    kernel_size: 5
    n_groups: 8
