"""State estimators: ŝ_t from the newest received camera packet and current proprioception (paper Sec. III-C).

Every estimator ends with the same completion step (``spaces.complete_with_proprio``): current
proprioception replaces the end-effector entries and the swing offset r and rate ṙ are recomputed. They
differ only in what they do with the packet before that step: :class:`HoldLast` uses it as it is, however old;
:class:`ConstantVelocity` moves it at its own velocities; the world model
(:class:`~swingrl.agents.world_model.WorldModelEstimator`) rolls it forward to the current step under the commands
executed since its capture.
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

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Stateless."""


class ConstantVelocity:
    """The newest packet's payload moved at its captured velocity for τ control periods, then completed.

    A reference for the world model (``swingrl eval-wm``): it uses the packet's own velocities, not the commands."""

    def __init__(self, control_dt: float):
        self.transition = np.eye(spaces.STATE_DIM) + spaces.kinematic_matrix(control_dt)

    def reset(self, obs: dict) -> None:
        """Stateless: the estimate depends on the current observation only."""

    def estimate(self, obs: dict) -> np.ndarray:
        age = int(obs["observation_age"][0])
        moved = np.linalg.matrix_power(self.transition, age) @ obs["packet"]
        return spaces.complete_with_proprio(moved, obs["proprio"])

    def record_command(self, action: np.ndarray) -> None:
        """Constant-velocity extrapolation ignores the commands."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Stateless (the transition is fixed by the control period)."""
