# The paper's real-robot DP-U: configs/paper/dp_unet.yaml scaled to U-DiT's ~93M parameters (widths
# 304 / 608 / 1216: 93.0M), as the paper does when it compares U-DiT, DiT and DP-U at one size.
base: dp_unet.yaml
trainer:
  default_root_dir: runs/paper_dp_unet_93m
model:
  width: 304
