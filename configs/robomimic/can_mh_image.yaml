# U-DiT on robomimic's Can from its 300 multi-human demos, two cameras and proprioception:
# the file can/mh/image_v15.hdf5 of robomimic v1.5.
# robomimic hosts no image files for v1.5: make it from the raw demos (with robomimic installed
# from source, in an environment of its own: its pins clash with udit's):
#   python -m robomimic.scripts.download_datasets --download_dir ~/robomimic --tasks can --dataset_types mh --hdf5_types raw
#   python -m robomimic.scripts.dataset_states_to_obs --done_mode 2 --dataset ~/robomimic/can/mh/demo_v15.hdf5 \
#     --output_name image_v15.hdf5 --camera_names agentview robot0_eye_in_hand --camera_height 84 --camera_width 84
# Then: udit fit --config configs/robomimic/can_mh_image.yaml (--data.path FILE for a copy elsewhere).
# Settings and where they come from: image.yaml.
base: image.yaml
trainer:
  default_root_dir: runs/robomimic/can_mh_image
data:
  path: ~/robomimic/can/mh/image_v15.hdf5
rollout:
  max_steps: 500           # Diffusion Policy's budget for mh (ph: 400); give udit eval --max_steps 500 too
