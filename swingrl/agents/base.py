"""The pieces every method is composed of (DESIGN.md, "Every method in the paper is a composition").

An :class:`Agent` sees only what a real controller sees — the observation dict of
:class:`swingrl.sim.env.HoistEnv` — never ``info``. Per control step it

  1. asks its :class:`Estimator` for ŝ_t (15-D, ``swingrl.spaces`` layout) from the newest packet, its age and
     current proprioception, given the commands it has executed so far;
  2. asks its :class:`Controller` for the pre-gate target ``u_base`` and the gated command ``G(u_base)``;
  3. optionally adds a residual ``a_res`` *before* the gate: ``a = G(u_base + a_res)`` (paper eq. merge); a
     :class:`ResidualAction` that carries ``swingrl-descent``'s descent command goes to the descent envelope's gate
     (``agents.descent``) with it;
  4. commits the executed command to the controller and the estimator.

Every piece has ``state_dict()`` / ``load_state_dict()`` of plain arrays and numbers (no live objects), so that a
trainer's checkpoint is data: an agent rebuilt by the same factory and loaded continues bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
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

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


class Controller(Protocol):
    def reset(self, obs: dict) -> None: ...

    def target(self, state: np.ndarray, obs: dict) -> np.ndarray:
        """u_base: the pre-gate velocity target (3,) from ŝ_t; must not change controller state."""

    def gate(self, target: np.ndarray, state: np.ndarray, descent_command: float | None = None) -> np.ndarray:
        """G(target): saturation, descent gating, smoothing — evaluated from the current controller state
        without changing it, so it can be called on u_base and on u_base + a_res alike. A ``descent_command`` is
        for a controller with the descent envelope; others refuse it (ValueError)."""

    def commit(self, action: np.ndarray, state: np.ndarray) -> None:
        """Advance the controller state with the command actually executed."""

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


class Residual(Protocol):
    def reset(self) -> None: ...

    def act(self, observation: np.ndarray) -> ResidualAction:
        """a_res from the 25-D actor observation o_t (spaces.actor_observation), with the descent command of a
        policy that may decide the descent (``swingrl-descent``)."""

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


@dataclass(frozen=True)
class ResidualAction:
    """What a residual policy outputs: the velocity residual a_res (3,) in m/s, and — from ``swingrl-descent``'s
    policy only — its descent command c ∈ [0, 1] (None: the policy decides no descent)."""

    velocity: np.ndarray
    descent_command: float | None = None

    def __post_init__(self):
        velocity = np.asarray(self.velocity, dtype=float)
        if velocity.shape != (3,):
            raise ValueError(f"a velocity residual has 3 entries (m/s), got shape {velocity.shape}")
        object.__setattr__(self, "velocity", velocity)
        if self.descent_command is not None:
            object.__setattr__(self, "descent_command", float(self.descent_command))

    @classmethod
    def from_output(cls, output: np.ndarray, descent_command: bool) -> "ResidualAction":
        """From a policy network's output row: [a_res] or, for a policy with a descent command, [a_res, c]."""
        output = np.asarray(output, dtype=float)
        if output.shape != (3 + int(descent_command),):
            raise ValueError(f"a policy {'with' if descent_command else 'without'} a descent command outputs "
                             f"{3 + int(descent_command)} entries, got shape {output.shape}")
        return cls(output[:3], float(output[3]) if descent_command else None)

    def as_array(self) -> np.ndarray:
        """[a_res] or [a_res, c] (a log's row)."""
        return self.velocity.copy() if self.descent_command is None else np.append(self.velocity,
                                                                                    self.descent_command)


@dataclass
class AgentStep:
    """What one control step produced, for logging and for the residual trainer."""

    state_estimate: np.ndarray  # ŝ_t (15,)
    target: np.ndarray  # u_base (3,), the prior's pre-gate target
    base_action: np.ndarray  # a_base = G(u_base) (3,)
    actor_observation: np.ndarray  # o_t = [ŝ_t, a_base, a_res_{t-1}, ξ] (25,), SI units
    residual: ResidualAction | None = None  # a_res (and a descent command), set by finish()
    action: np.ndarray | None = None  # a = G(u_base + a_res) (3,), set by finish() (as supervised, if it was)

    def state_dict(self) -> dict:
        state = {k: None if v is None else np.array(v) for k, v in vars(self).items() if k != "residual"}
        residual = self.residual
        return {**state, "residual": None if residual is None else
                {"velocity": residual.velocity.copy(), "descent_command": residual.descent_command}}

    @classmethod
    def from_state_dict(cls, state: dict | None) -> "AgentStep | None":
        if state is None:
            return None
        arrays = {k: None if v is None else np.asarray(v) for k, v in state.items() if k != "residual"}
        residual = state["residual"]
        return cls(**arrays, residual=None if residual is None else ResidualAction(residual["velocity"],
                                                                                    residual["descent_command"]))


class Agent:
    """Estimator + controller (+ residual): one policy for HoistEnv observations.

    One control step is ``prepare(obs)`` (ŝ_t, u_base, a_base, o_t; no state changes) then ``finish(a_res)``
    (a = G(u_base + a_res), committed to controller and estimator). ``act`` does both with the agent's own
    residual; a trainer that runs one batched network for N simulations calls the two halves itself.
    """

    def __init__(self, estimator: Estimator, controller: Controller, residual: Residual | None = None):
        self.estimator, self.controller, self.residual = estimator, controller, residual
        self._prev_residual = np.zeros(3)
        self._pending: AgentStep | None = None
        self.last: AgentStep | None = None

    def reset(self, obs: dict) -> None:
        self.estimator.reset(obs)
        self.controller.reset(obs)
        if self.residual is not None:
            self.residual.reset()
        self._prev_residual = np.zeros(3)
        self._pending = None
        self.last = None

    def prepare(self, obs: dict, state_estimate: np.ndarray | None = None) -> AgentStep:
        """ŝ_t, u_base and a_base = G(u_base) from the same controller state, and o_t for the residual.

        ``state_estimate``: ŝ_t when the caller has run this agent's estimator on ``obs`` itself (a batched agent
        estimates all its simulations at once)."""
        state = self.estimator.estimate(obs) if state_estimate is None else state_estimate
        target = self.controller.target(state, obs)
        base_action = self.controller.gate(target, state)
        o = spaces.actor_observation(state, base_action, self._prev_residual, obs["context"])
        self._pending = AgentStep(state, target, base_action, o)
        return self._pending

    def finish(self, residual: ResidualAction | None = None,
               supervise: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """Execute a = G(u_base + a_res) (a_base when there is no residual) and commit it; a descent command goes
        to the controller's gate with u_base + a_res.

        ``supervise``: a safety layer between the agent and the robot (``swingrl.rig.supervisor``) mapping a to the
        command the robot will really execute; that command is committed and returned, so the controller and the
        estimator follow what the robot did."""
        step = self._pending
        if step is None:
            raise RuntimeError("finish() needs a prepare() of the same control step first")
        if residual is None:
            residual, action = ResidualAction(np.zeros(3)), step.base_action
        elif not isinstance(residual, ResidualAction):
            raise TypeError(f"a residual is a ResidualAction (agents.base), got {type(residual).__name__}")
        elif residual.descent_command is None:
            action = self.controller.gate(step.target + residual.velocity, step.state_estimate)
        else:
            action = self.controller.gate(step.target + residual.velocity, step.state_estimate,
                                          residual.descent_command)
        if supervise is not None:
            action = np.asarray(supervise(action), dtype=float)
        self.controller.commit(action, step.state_estimate)
        self.estimator.record_command(action)
        self._prev_residual = residual.velocity  # o_t's a_res_{t-1} is the velocity residual
        step.residual, step.action = residual, action
        self._pending, self.last = None, step
        return action

    def act(self, obs: dict) -> np.ndarray:
        step = self.prepare(obs)
        residual = None if self.residual is None else self.residual.act(step.actor_observation)
        return self.finish(residual)

    def state_dict(self) -> dict:
        """Every piece's state and the step in progress: what continues this episode after a restart."""
        return {"estimator": self.estimator.state_dict(), "controller": self.controller.state_dict(),
                "residual": None if self.residual is None else self.residual.state_dict(),
                "prev_residual": self._prev_residual.copy(),
                "pending": None if self._pending is None else self._pending.state_dict(),
                "last": None if self.last is None else self.last.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Into an agent of the same composition (built by the same factory)."""
        if (state["residual"] is None) != (self.residual is None):
            raise ValueError("the saved agent and this one differ in having a residual")
        self.estimator.load_state_dict(state["estimator"])
        self.controller.load_state_dict(state["controller"])
        if self.residual is not None:
            self.residual.load_state_dict(state["residual"])
        self._prev_residual = np.array(state["prev_residual"], dtype=float)
        self._pending = AgentStep.from_state_dict(state["pending"])
        self.last = AgentStep.from_state_dict(state["last"])
