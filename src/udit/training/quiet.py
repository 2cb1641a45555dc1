"""What reaches a run's terminal: udit's own lines, Lightning's progress bar and real warnings.

Lightning's device banner and tips, its notes on settings udit chose on purpose, and wandb's own
chatter are filtered here, and only here; udit says once where the run and its wandb data are
(:mod:`udit.training.cli`). A warning that is not listed here still reaches the terminal.
"""

from __future__ import annotations

import logging
import re
import warnings

# Lightning's informational lines (rank_zero_info), matched from their start.
LIGHTNING_LINES = re.compile(
    r"(GPU|TPU|HPU|IPU) available: "  # the device banner: udit's run line and --trainer.* say what runs
    r"|💡 Tip"  # advertisements of Lightning's other products
    r"|`Trainer\.fit` stopped: "  # udit's closing run line gives the step reached
    r"|Seed set to "  # the seed is in the run's config.yaml and in every record udit writes
)
# Warnings about choices udit makes on purpose, or about the libraries' own internals.
WARNINGS = [
    r"The number of training batches \(\d+\) is smaller than the logging interval",  # short epochs: steps count
    r"`isinstance\(treespec, LeafSpec\)` is deprecated",  # inside Lightning, not udit's to change
    # under DDP: the rollouts' episodes and the sampled-action errors are gathered on every rank before
    # they are logged, so Lightning's advice to reduce them across ranks does not apply
    r"It is recommended to use `self\.log\('(rollout|val_action|test_action)/",
]


class _Banner(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not LIGHTNING_LINES.match(record.getMessage())


def quiet() -> None:
    """Install the filters (idempotent: a notebook may fit many times). Filters, not logger levels: a
    level raised here would also silence udit's own lines, which go through Lightning's loggers."""
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero",
                 "lightning.pytorch.accelerators.cuda", "lightning.fabric.utilities.seed"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, _Banner) for f in logger.filters):
            logger.addFilter(_Banner())
    for message in WARNINGS:
        warnings.filterwarnings("ignore", message=message)
