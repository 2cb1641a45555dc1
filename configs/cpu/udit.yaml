# U-DiT on a laptop CPU: configs/udit.yaml in its own run folder (2,781,063 noise-network parameters).
# The five policies in configs/cpu/ are deltas on configs/udit.yaml: they share its data (100 scripted
# Lift demos, low-dim), observation encoder (a 64-D MLP per step), chunk (16 / To 2 / Ta 8), optimiser
# schedule, EMA and rollouts, and their noise networks (ACT: its transformer) are matched to U-DiT's
# 2.78M parameters within 2% (`udit params --config configs/cpu/<name>.yaml`), so a CPU comparison is
# a fair one.
base: ../udit.yaml
trainer:
  default_root_dir: runs/cpu_udit
