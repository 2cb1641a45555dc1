# The paper's ACT baseline (GPU-sized): the action-chunking transformer (ACT's 512-wide, 8-head,
# 3200 feed-forward transformer with 4 encoder layers; one decoder layer, which is all ACT's released
# code used of its 7; no CVAE latent, as the paper ran it; lr 1e-5, weight decay 1e-4; temporal
# ensembling with m = 0.01, which predicts at every step: n_action_steps 1) on the same two-camera data, encoders and 32-step chunk as
# configs/paper/udit.yaml. It is a second policy type, so the model section names its class.
base: udit.yaml
trainer:
  default_root_dir: runs/paper_act
model:
  class_path: udit.ACTPolicy
  init_args:
    width: 512
    n_heads: 8
    ff_dim: 3200
    enc_layers: 4
    dec_layers: 1
    dropout: 0.1
    temporal_ensemble: 0.01
    n_action_steps: 1
    lr: 1.0e-05
    weight_decay: 0.0001
    betas: [0.9, 0.999]
