# ACT on a laptop CPU: width 208, 8 heads, feed-forward 832, 4 encoder layers and 1 decoder layer,
# L1 loss, weight decay 1e-4 (2,802,807 parameters, +0.8%).
# The five policies in configs/cpu/ are deltas on configs/udit.yaml: they share its data (100 scripted
# Lift demos, low-dim), observation encoder (a 64-D MLP per step), chunk (16 / To 2 / Ta 8), optimiser
# schedule, EMA and rollouts, and their noise networks (ACT: its transformer) are matched to U-DiT's
# 2.78M parameters within 2% (`udit params --config configs/cpu/<name>.yaml`), so a CPU comparison is
# a fair one.
base: ../udit.yaml
trainer:
  default_root_dir: runs/cpu_act
model:
  class_path: udit.ACTPolicy
  init_args:
    width: 208
    n_heads: 8
    ff_dim: 832
    enc_layers: 4
    dec_layers: 1
    dropout: 0.1
    weight_decay: 0.0001
