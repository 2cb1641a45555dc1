# DP-T at Diffusion Policy's own Lift low-dim settings (its lift_lowdim transformer task config):
# 8 pre-norm decoder layers, 4 heads, width 256, attention dropout 0.3, causal self-attention and
# the t >= s - 1 memory mask over [step, obs 1, obs 2] condition tokens, horizon 10, two raw 19-D
# observation tokens (identity encoder); AdamW betas (0.9, 0.95), weight decay 1e-3 on linear and
# attention weights only, 1000 warm-up steps. Its noise network has the reference's 8,965,895
# parameters (`udit params --config configs/reference/dp_transformer_lift_lowdim.yaml`).
base: ../udit.yaml
trainer:
  max_steps: 100000
  default_root_dir: runs/reference_dp_transformer_lift_lowdim
  check_val_every_n_epoch: 50
model:
  backbone: transformer
  width: 256
  depth: [8]
  head_dim: 64
  dropout: 0.3
  backbone_kwargs:
    p_drop_emb: 0.0
    causal_attn: true
  obs_encoder: identity
  horizon: 10
  sampler: ddpm
  num_inference_steps: 100
  lr: 0.0001
  weight_decay: 0.001
  betas: [0.9, 0.95]
  warmup_steps: 1000
checkpoint:
  every_n_epochs: 50
rollout:
  n_episodes: 50
