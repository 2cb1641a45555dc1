# DP-U on a laptop CPU: Diffusion Policy's 1-D conditional U-Net at widths 48 / 96 / 192 with two
# residual blocks per level, a 96-wide step embedding, kernel 5, 8 GroupNorm groups (2,833,063
# parameters, +1.9%).
# The five policies in configs/cpu/ are deltas on configs/udit.yaml: they share its data (100 scripted
# Lift demos, low-dim), observation encoder (a 64-D MLP per step), chunk (16 / To 2 / Ta 8), optimiser
# schedule, EMA and rollouts, and their noise networks (ACT: its transformer) are matched to U-DiT's
# 2.78M parameters within 2% (`udit params --config configs/cpu/<name>.yaml`), so a CPU comparison is
# a fair one.
base: ../udit.yaml
trainer:
  default_root_dir: runs/cpu_dp_unet
model:
  backbone: unet
  width: 48
  depth: [2, 2, 2]
  backbone_kwargs:
    step_dim: 96
    kernel_size: 5
    n_groups: 8
