"""Where an action chunk sits in time: the one definition the datamodule and the policies share.

A chunk covers ``horizon`` steps. Its first ``n_obs_steps`` steps are the observation window, and
index ``now = n_obs_steps - 1`` is the present: the window's last observation and the first action
to execute. A policy executes ``n_action_steps`` actions from ``now`` before it predicts again
(receding horizon)::

    step      0   1   2   3   4   5   ...   horizon-1
    obs       o   o                               (n_obs_steps = 2)
    executed      a   a   a   a ...               (n_action_steps from now = 1)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from udit.errors import UditError

# How far a training window may run past a demo's end (``ChunkGeometry.window_starts``).
PadAfter = Literal["action_steps", "horizon"]
PAD_AFTER = get_args(PadAfter)


@dataclass(frozen=True)
class ChunkGeometry:
    horizon: int
    n_obs_steps: int
    n_action_steps: int

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise UditError(f"--model.horizon={self.horizon}: must be at least 1")
        if self.n_obs_steps < 1 or self.horizon < self.n_obs_steps:
            raise UditError(f"--model.n_obs_steps={self.n_obs_steps}: must be in 1..horizon ({self.horizon})")
        if not 0 < self.n_action_steps <= self.horizon - self.now:
            raise UditError(f"--model.n_action_steps={self.n_action_steps}: must be in 1..horizon-n_obs_steps+1 "
                            f"({self.horizon - self.now})")

    @property
    def now(self) -> int:
        """Index of the present step within the chunk."""
        return self.n_obs_steps - 1

    @property
    def executed(self) -> slice:
        """The actions of a chunk that run before the next prediction."""
        return slice(self.now, self.now + self.n_action_steps)

    def window_starts(self, length: int, pad_after: str = "action_steps") -> range:
        """Start steps of every training window over a demonstration of ``length`` steps.

        A window may start up to ``n_obs_steps - 1`` steps before the demo, and end after it by
        ``pad_after`` (the missing steps repeat the edge): ``action_steps``, Diffusion Policy's
        ``n_action_steps - 1`` steps, which leaves a demo's last ``horizon - n_action_steps - now``
        steps never the present one (harmless on long demos; on demos little longer than the
        chunk it leaves most of each episode out); ``horizon``, until the present is the demo's
        last step, so every step is the present of one window.
        """
        if pad_after not in PAD_AFTER:
            raise UditError(f"pad_after={pad_after!r}: choose one of {', '.join(PAD_AFTER)}")
        if pad_after == "horizon":
            return range(-self.now, length - self.now)
        return range(-self.now, length - self.horizon + self.n_action_steps)
