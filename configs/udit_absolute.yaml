# The default run with absolute actions: the policy predicts the OSC controller's goal pose with the
# rotation as two matrix columns (10-D, continuous; Diffusion Policy's choice), and rollouts switch
# the controller to absolute input.
base: udit.yaml
trainer:
  default_root_dir: runs/udit_lift_absolute
data:
  action_space: absolute_6d
