"""The pieces every method is composed of (DESIGN.md, "Every method in the paper is a composition").

An :class:`Agent` sees only what a real controller sees — the observation dict of
:class:`swingrl.sim.env.HoistEnv` — never ``info``. Per control step it

  1. asks its :class:`Estimator` for ŝ_t (15-D, ``swingrl.spaces`` layout) from the newest packet, its age and
     current proprioception, given the commands it has executed so far;
  2. asks its :class:`Controller` for the pre-gate target ``u_base`` and the gated command ``G(u_base)``;
  3. optionally adds a residual ``a_res`` *before* the gate: ``a = G(u_base + a_res)`` (paper eq. merge);
  4. commits the executed command to the controller and the estimator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swingrl import spaces


class Estimator(Protocol):
    def reset(self, obs: dict) -> None: ...

    def estimate(self, obs: dict) -> np.ndarray:
        """ŝ_t (15,) from the observation at step t (proprioception replaced and r, ṙ recomputed)."""

    def record_command(self, action: np.ndarray) -> None:
        """The velocity command executed at step t (needed to roll the state forward)."""


class Controller(Protocol):
    def reset(self, obs: dict) -> None: ...

    def target(self, state: np.ndarray, obs: dict) -> np.ndarray:
        """u_base: the pre-gate velocity target (3,) from ŝ_t; must not change controller state."""

    def gate(self, target: np.ndarray, state: np.ndarray) -> np.ndarray:
        """G(target): saturation, descent gating, smoothing — evaluated from the current controller state
        without changing it, so it can be called on u_base and on u_base + a_res alike."""

    def commit(self, action: np.ndarray, state: np.ndarray) -> None:
        """Advance the controller state with the command actually executed."""


class Residual(Protocol):
    def reset(self) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray:
        """a_res (3,) from the 25-D actor observation o_t (spaces.actor_observation)."""


@dataclass
class AgentStep:
    """What one act() produced, for logging and for the residual trainer."""

    state_estimate: np.ndarray
    target: np.ndarray
    base_action: np.ndarray
    residual: np.ndarray
    action: np.ndarray


class Agent:
    """Estimator + controller (+ residual): one policy for HoistEnv observations."""

    def __init__(self, estimator: Estimator, controller: Controller, residual: Residual | None = None):
        self.estimator, self.controller, self.residual = estimator, controller, residual
        self._prev_residual = np.zeros(3)
        self.last: AgentStep | None = None

    def reset(self, obs: dict) -> None:
        self.estimator.reset(obs)
        self.controller.reset(obs)
        if self.residual is not None:
            self.residual.reset()
        self._prev_residual = np.zeros(3)
        self.last = None

    def act(self, obs: dict) -> np.ndarray:
        state = self.estimator.estimate(obs)
        target = self.controller.target(state, obs)
        base_action = self.controller.gate(target, state)
        residual = np.zeros(3)
        action = base_action
        if self.residual is not None:
            o = spaces.actor_observation(state, base_action, self._prev_residual, obs["context"])
            residual = np.asarray(self.residual.act(o), dtype=float)
            action = self.controller.gate(target + residual, state)
        self.controller.commit(action, state)
        self.estimator.record_command(action)
        self._prev_residual = residual
        self.last = AgentStep(state, target, base_action, residual, action)
        return action
