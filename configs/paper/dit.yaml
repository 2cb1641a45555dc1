# The paper's DiT-policy baseline (GPU-sized): a ScaleDP-style AdaLN-Zero transformer at one
# resolution, built from U-DiT's block, at the same ~93M parameters (width 800, 8 blocks, 16 heads:
# 93.4M) and on the same two-camera data, encoders, chunk and schedule as configs/paper/udit.yaml,
# with the published DiT-policy sampler (dit-policy: DDIM, 8 evaluation steps of the 100-step schedule).
base: udit.yaml
trainer:
  default_root_dir: runs/paper_dit
model:
  backbone: dit
  width: 800
  depth: [8]
  head_dim: 50
  num_inference_steps: 8
