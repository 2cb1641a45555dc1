"""Lightning glue: the CLI class, the datamodule, EMA, the rollout callback, run directories and checkpoints."""
