# The paper's DP-U baseline in simulation (GPU-sized): Diffusion Policy's 1-D conditional U-Net at its
# own robomimic image size, which the paper uses in simulation (widths 512 / 1024 / 2048, two residual
# blocks per level, 128-D step embedding: 255.6M), with Diffusion Policy's published sampler (DDPM,
# 100 steps), on the same data, encoders, chunk and schedule as configs/paper/udit.yaml. The paper's
# real-robot DP-U, scaled to U-DiT's ~93M, is configs/paper/dp_unet_93m.yaml.
base: udit.yaml
trainer:
  default_root_dir: runs/paper_dp_unet
model:
  backbone: unet
  width: 512
  depth: [2, 2, 2]
  head_dim: 32
  backbone_kwargs:
    step_dim: 128
    kernel_size: 5
    n_groups: 8
  sampler: ddpm
  num_inference_steps: 100
