# DP-T on a laptop CPU: Diffusion Policy's transformer at width 176, 5 layers, 4 heads, attention
# dropout 0.3, weight decay 1e-3 on linear and attention weights, betas 0.9 / 0.95 (2,761,271
# parameters, -0.7%).
# The five policies in configs/cpu/ are deltas on configs/udit.yaml: they share its data (100 scripted
# Lift demos, low-dim), observation encoder (a 64-D MLP per step), chunk (16 / To 2 / Ta 8), optimiser
# schedule, EMA and rollouts, and their noise networks (ACT: its transformer) are matched to U-DiT's
# 2.78M parameters within 2% (`udit params --config configs/cpu/<name>.yaml`), so a CPU comparison is
# a fair one.
base: ../udit.yaml
trainer:
  default_root_dir: runs/cpu_dp_transformer
model:
  backbone: transformer
  width: 176
  depth: [5]
  head_dim: 44
  dropout: 0.3
  weight_decay: 0.001
  betas: [0.9, 0.95]
