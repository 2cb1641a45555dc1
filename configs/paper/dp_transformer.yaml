# The paper's DP-T baseline (GPU-sized): Diffusion Policy's transformer at its own image settings
# (8 layers, 4 heads, width 256, attention dropout 0.3, causal masks, weight decay 1e-3 on linear and
# attention weights, betas 0.9 / 0.95), trained twice as long (3000 epochs) as the paper did, since
# it is slower to converge, with Diffusion Policy's published sampler (DDPM, 100 steps). Same data,
# encoders and chunk as configs/paper/udit.yaml.
base: udit.yaml
trainer:
  max_epochs: 3000
  default_root_dir: runs/paper_dp_transformer
model:
  backbone: transformer   # width 256 and head_dim 64 (4 heads) from configs/paper/udit.yaml
  depth: [8]
  dropout: 0.3
  weight_decay: 0.001
  betas: [0.9, 0.95]
  warmup_steps: 1000
  sampler: ddpm
  num_inference_steps: 100
