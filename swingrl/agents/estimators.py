"""State estimators: ŝ_t from the newest received camera packet and current proprioception (paper Sec. III-C).

Every estimator ends with the same completion step (``spaces.complete_with_proprio``): current
proprioception replaces the end-effector entries and the swing offset r and rate ṙ are recomputed. They
differ only in what they do with the packet before that step: :class:`HoldLast` uses it as it is, however old;
the world model (later) rolls it forward to the current step under the commands executed since its capture.
"""

from __future__ import annotations

import numpy as np

from swingrl import spaces


class HoldLast:
    """The newest received packet, held while frames are lost or delayed (the channel keeps delivering it)."""

    def reset(self, obs: dict) -> None:
        """Nothing to reset: the estimate is a function of the current observation alone."""

    def estimate(self, obs: dict) -> np.ndarray:
        return spaces.complete_with_proprio(obs["packet"], obs["proprio"])

    def record_command(self, action: np.ndarray) -> None:
        """Hold-last ignores the executed commands (it does not propagate the packet)."""
