# DP-U (Diffusion Policy's 1-D temporal U-Net) on Lift from the two cameras of
# configs/udit_image.yaml: the same data, camera encoder, recipe and rollouts, with the backbone of
# configs/cpu/dp_unet.yaml (sized to U-DiT's 2.78M parameters on low-dim Lift). The robustness
# table's baseline (configs/grid/robustness.yaml). With the camera features as its condition, its
# noise network has 3.23M parameters to U-DiT's 2.88M (udit params: the U-Net's FiLM layers grow
# with the condition); both share the 0.50M-parameter small_cnn camera encoders.
base: ../udit_image.yaml
trainer:
  default_root_dir: runs/cpu_dp_unet_image
model:
  backbone: unet
  width: 48
  depth: [2, 2, 2]
  backbone_kwargs:
    step_dim: 96
    kernel_size: 5
    n_groups: 8
