"""Every limit, period and threshold of the task, defined once: the env's configuration as frozen values.

This module is the ground floor of the simulator: it imports nothing from swingrl, so the observation layout
(``swingrl.spaces``), the controllers' gate and the world model can derive their limits and control period
from here instead of copying numbers. :class:`EnvConfig` is what an env is built with and what
``swingrl.agents.methods.make_agent`` hands to every agent.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np


@dataclass(frozen=True)
class PhysicsOptions:
    """Integrator settings, chosen by `benchmarks/sim_speed.py` (docs/simulation.md, "Physics settings")."""

    timestep: float = 0.004  # s
    solver: str = "PGS"  # mjtSolver name without prefix: PGS, CG or Newton
    iterations: int = 30
    ls_iterations: int = 10
    integrator: str = "Euler"
    cone: str = "pyramidal"
    equality_timeconst: float = 0.008  # s; loop closure time constant (>= 2 timesteps)
    equality_impedance: float = 0.999  # near-rigid loop closure so the cables do not stretch visibly
    contact_timeconst: float = 0.008  # s


@dataclass(frozen=True)
class ActuationLimits:
    """End-effector limits. Commands beyond the velocity limits are clipped, not rejected."""

    max_speed_xy: float = 0.30  # m/s per horizontal axis
    max_speed_z: float = 0.15  # m/s
    max_accel_xy: float = 1.0  # m/s^2 per horizontal axis
    max_accel_z: float = 0.5  # m/s^2
    latency_steps: int = 1  # control periods between a command and its execution

    @property
    def max_speed(self) -> np.ndarray:
        return np.array([self.max_speed_xy, self.max_speed_xy, self.max_speed_z])

    @property
    def max_accel(self) -> np.ndarray:
        return np.array([self.max_accel_xy, self.max_accel_xy, self.max_accel_z])

    def max_change(self, control_dt: float) -> np.ndarray:
        """The largest change of the executed velocity command in one control period (m/s per axis)."""
        return self.max_accel * control_dt

    def clip(self, command: np.ndarray) -> np.ndarray:
        """A velocity command clipped to the speed limits, as the env executes it."""
        speed = self.max_speed
        return np.minimum(np.maximum(command, -speed), speed)


@dataclass(frozen=True)
class OutcomeConfig:
    """Seating and failure thresholds (the rules are `swingrl.sim.task.failure_of` and `pins`)."""

    seat_height_tolerance: float = 0.004  # m, payload within this of its seated height …
    seat_max_tilt: float = 0.05  # rad, … and this level
    entry_depth: float = 0.001  # m, a pin has entered once its top is this far inside the socket mouth
    entry_tolerance: float = 0.001  # m, slack on "within clearance" for contact penetration
    rest_on_pin_steps: int = 20  # control steps of unentered pin contact that count as resting on a pin
    max_tilt: float = 0.35  # rad (20°)
    workspace_radius: float = 0.60  # m, payload or end-effector farther than this from the target
    min_cable_height: float = 0.5  # fraction of L; end-effector closer above the payload top means slack cables
    max_speed: float = 20.0  # m/s, any generalised velocity beyond this is a simulator blow-up


@dataclass(frozen=True)
class RewardConfig:
    """The reward of one control step (`swingrl.sim.task.reward_terms`), every term bounded.

    r_t = time + shaping + success + failure + timeout, with the terms

    * time: `-time_cost` (−0.015), every step;
    * shaping: γΦ(s_{t+1}) − Φ(s_t), Φ(s_{t+1}) := 0 if terminated, every step;
    * success: `+success` (+10), on a strict seating (no premature contact);
    * failure: `failure` (−10), on tilt, workspace exit or slack cables, resting on a pin, simulator blow-up;
    * timeout: `timeout` (−5), when the horizon is reached unseated.

    The potential is Φ(s) = −alignment·min(d/alignment_scale, 1) − swing·min(θ/swing_scale, 1) with d the
    payload's horizontal distance from the target and θ the swing angle, so Φ ∈ [−1, 0] and one step's shaping
    lies in [−1, +1]. Why this form:

    * Potential-based shaping (Ng et al. 1999) with the learner's γ is policy-invariant: the discounted shaping
      of a whole episode telescopes to −Φ(s_0) when it ends by termination (Φ of a terminal state is 0), so it
      guides learning (approach the target, damp the swing) without changing which policy is optimal, and it
      cannot be farmed: hovering aligned earns nothing from it. A per-step bonus for being aligned would pay for
      waiting (the former +0.05 per step made hovering aligned until the timeout worth as much as seating).
    * The time cost makes every step of waiting cost, so a prompt seating returns more than a late one. It
      exceeds (1 − γ)·max|Φ| = 0.01, the most a step of standing still can earn from the shaping (γΦ − Φ =
      (1 − γ)|Φ|), so no state makes waiting pay, discounted or not.
    * The success bonus is paid only for a strict seating: pins touched before entering their sockets forfeit
      it (contact-free insertion first); a broad-only seating ends the episode with neither bonus nor penalty.
    * Failure (−10) costs more than a timeout (−5): a learner gains nothing by ending a hopeless episode
      early, and any strict seating, however late (at most 300·0.015 = 4.5 of time cost), beats both.

    `tests/test_reward.py` checks each term and the ordering of returns (γ = 0.99 and undiscounted) on
    scripted episodes: prompt strict seating > late strict seating > broad-only seating > timeout > failure.
    """

    alignment: float = 0.5  # weight of the alignment potential (at d >= alignment_scale: −0.5)
    alignment_scale: float = 0.05  # m
    swing: float = 0.5  # weight of the swing potential (at θ >= swing_scale: −0.5)
    swing_scale: float = 0.0873  # rad (5°)
    discount: float = 0.99  # γ of the shaping, the learner's: `swingrl train` refuses another --ppo.gamma
    time_cost: float = 0.015  # per control step
    success: float = 10.0  # strict seating
    failure: float = -10.0  # any failure but timeout
    timeout: float = -5.0


DEFAULT_CONTROL_DT = 0.1  # s (10 Hz); read it through EnvConfig().control_dt or an env's config
END_EFFECTORS = ("gantry", "iiwa14")  # what carries the cable anchors (swingrl.sim.end_effector)
EndEffectorName = Literal["gantry", "iiwa14"]


@dataclass(frozen=True)
class EnvConfig:
    control_dt: float = DEFAULT_CONTROL_DT  # s, the control period every agent must use
    episode_steps: int = 300  # 30 s timeout at 10 Hz
    physics: PhysicsOptions = field(default_factory=PhysicsOptions)
    limits: ActuationLimits = field(default_factory=ActuationLimits)
    outcome: OutcomeConfig = field(default_factory=OutcomeConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    end_effector: EndEffectorName = "gantry"
    """What carries the cable anchors: the ideal x/y/z slide gantry, or the KUKA LBR iiwa 14 arm (swingrl.sim.iiwa14)
    driven by differential IK; both take the same limited, delayed Cartesian velocity command."""

    def __post_init__(self):
        if self.end_effector not in END_EFFECTORS:
            raise ValueError(f"end_effector must be one of {', '.join(END_EFFECTORS)}, got {self.end_effector!r}")

    def for_level(self, level) -> "EnvConfig":
        """This config with the episode length of a level that sets its own (a `Level.horizon`, e.g.
        `L6:horizon=60`); other levels keep `episode_steps`."""
        return replace(self, episode_steps=level.episode_steps(self.control_dt, self.episode_steps))

    @property
    def substeps(self) -> int:
        n = int(round(self.control_dt / self.physics.timestep))
        if n < 1 or abs(n * self.physics.timestep - self.control_dt) > 1e-9:
            raise ValueError(f"control_dt {self.control_dt} is not a multiple of timestep {self.physics.timestep}")
        return n
