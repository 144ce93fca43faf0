"""The task's rules as pure functions: swing metrics, pin evidence, the outcome and the reward.

:class:`swingrl.sim.core.HoistCore` measures (task state, pin sensors, cable room) and calls these once per
simulation and control step; nothing here touches MuJoCo or keeps state, so every rule is tested on its own
(``tests/test_outcome.py``, ``tests/test_reward.py``). They run on plain floats, one simulation at a time: at
the N of an env the scalar formulas are cheaper than NumPy calls, and the C library's trigonometry is the same
on every CPU (see the core's docstring).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from swingrl.sim.config import OutcomeConfig, RewardConfig

FAILURES = ("timeout", "resting_on_pin", "excessive_tilt", "workspace_exit", "simulator_unstable")


def swing_metrics(r: tuple[float, float], r_dot: tuple[float, float], cable_length: float, mass: float,
                  gravity: float) -> tuple[float, float]:
    """Swing angle θ = arcsin(|r|/L) (rad) and swing energy ½m|ṙ|² + mgL(1 − cos θ) (J)."""
    theta = math.asin(min(math.hypot(r[0], r[1]) / cable_length, 1.0))
    kinetic = 0.5 * mass * (r_dot[0] * r_dot[0] + r_dot[1] * r_dot[1])
    return theta, float(kinetic + mass * gravity * cable_length * (1.0 - math.cos(theta)))


class PinEvidence(NamedTuple):
    touched_unentered: bool  # some pin touched the payload outside its socket in some substep (premature contact)
    rest_steps: int  # consecutive control steps ending with such a contact
    seated: bool  # low and level with every pin inside its socket at the end of the step


def pins(cfg: OutcomeConfig, contact: np.ndarray, socket_rel: np.ndarray, entry_limit: float, low: bool,
         tilt: float, rest_steps: int) -> PinEvidence:
    """Pin evidence of one control step from the per-substep sensors.

    ``contact`` (K, 4): pin-payload contact flags of K substeps; ``socket_rel`` (K, 12): each socket mouth
    relative to its pin top; ``entry_limit``: clearance + entry tolerance (m); ``low``: the payload is within
    the seat height tolerance; ``rest_steps``: the count after the previous step.
    """
    touching = contact > 0
    if not (low or np.count_nonzero(touching)):  # far above the pins with no contact: nothing to test
        return PinEvidence(False, 0, False)
    rel = socket_rel.reshape(-1, 4, 3)
    entered = ((rel[..., 2] < -cfg.entry_depth) & (np.abs(rel[..., 0]) <= entry_limit)
               & (np.abs(rel[..., 1]) <= entry_limit))
    touching_unentered = touching & ~entered
    rest = rest_steps + 1 if np.count_nonzero(touching_unentered[-1]) else 0
    seated = low and bool(entered[-1].all()) and tilt <= cfg.seat_max_tilt
    return PinEvidence(bool(np.count_nonzero(touching_unentered)), rest, seated)


def failure_of(cfg: OutcomeConfig, *, unstable: bool, seated: bool, tilt: float, payload_distance: float,
               ee_distance: float, cable_room: float, min_cable_room: float, rest_steps: int, step: int,
               horizon: int) -> str | None:
    """The failure that ends the episode after this step (one of ``FAILURES``), or None.

    In order of precedence: a simulator blow-up; a seating (no failure); excessive tilt; leaving the workspace
    (payload or end-effector beyond the radius, or slack cables); resting on a pin; the horizon.
    """
    if unstable:
        return "simulator_unstable"
    if seated:
        return None
    if tilt > cfg.max_tilt:
        return "excessive_tilt"
    if max(payload_distance, ee_distance) > cfg.workspace_radius or cable_room < min_cable_room:
        return "workspace_exit"
    if rest_steps >= cfg.rest_on_pin_steps:
        return "resting_on_pin"
    if step >= horizon:
        return "timeout"
    return None


class Outcome(NamedTuple):
    seated: bool  # broad success
    strict: bool  # seated without premature contact
    failure: str | None
    terminated: bool  # seated or failed (not by timeout): no bootstrap
    truncated: bool  # timeout: bootstrap from the final observation


def outcome(seated: bool, premature_contact: bool, failure: str | None) -> Outcome:
    truncated = failure == "timeout"
    terminated = seated or (failure is not None and not truncated)
    return Outcome(seated, seated and not premature_contact, failure, terminated, truncated)


def potential(cfg: RewardConfig, payload_distance: float, swing_angle: float) -> float:
    """Φ(s) ∈ [−(alignment + swing), 0]: 0 aligned and still, its minimum far off or swinging hard."""
    return -(cfg.alignment * min(payload_distance / cfg.alignment_scale, 1.0)
             + cfg.swing * min(swing_angle / cfg.swing_scale, 1.0))


class RewardTerms(NamedTuple):
    time: float
    shaping: float
    success: float
    failure: float
    timeout: float

    @property
    def total(self) -> float:
        return self.time + self.shaping + self.success + self.failure + self.timeout


def reward_terms(cfg: RewardConfig, potential_before: float, potential_after: float, result: Outcome) -> RewardTerms:
    """The terms of one step's reward (see :class:`RewardConfig`); Φ of a terminated step's state counts as 0."""
    after = 0.0 if result.terminated else potential_after
    failed = result.failure is not None and not result.truncated
    return RewardTerms(
        time=-cfg.time_cost,
        shaping=cfg.discount * after - potential_before,
        success=cfg.success if result.strict else 0.0,
        failure=cfg.failure if failed else 0.0,
        timeout=cfg.timeout if result.truncated else 0.0,
    )


def reward(cfg: RewardConfig, potential_before: float, potential_after: float, result: Outcome) -> float:
    return reward_terms(cfg, potential_before, potential_after, result).total
