# U-DiT on robomimic's Lift from its 300 multi-human demos, low-dim observations:
# the file lift/mh/low_dim_v15.hdf5 of robomimic v1.5.
# Download it (with robomimic installed from source, in an environment of its own: its pins
# clash with udit's):
#   python -m robomimic.scripts.download_datasets --download_dir ~/robomimic --tasks lift --dataset_types mh --hdf5_types low_dim
# Then: udit fit --config configs/robomimic/lift_mh_low_dim.yaml (--data.path FILE for a copy elsewhere).
# Settings and where they come from: low_dim.yaml.
base: low_dim.yaml
trainer:
  default_root_dir: runs/robomimic/lift_mh_low_dim
data:
  path: ~/robomimic/lift/mh/low_dim_v15.hdf5
rollout:
  max_steps: 500           # Diffusion Policy's budget for mh (ph: 400); give udit eval --max_steps 500 too
