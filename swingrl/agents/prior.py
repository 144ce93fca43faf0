"""The anti-swing prior (paper eq. prior) and the gate G shared by every classical controller.

G turns a velocity target into the executed command (paper eq. merge): horizontal speed saturation, a
vertical target that can only descend and is attenuated by alignment and height (the descent rule), and a
bounded change per step. It is a pure function of (target, ŝ_t, previous command), so a controller can evaluate it
on u_base and on u_base + a_res from the same state; only ``commit`` advances that state. ``swingrl-descent``'s
envelope (beyond the paper) is a gate of its own around this one (:mod:`swingrl.agents.descent`).

G's speed and change limits are not numbers of its own: :meth:`Gate.for_env` derives them from the env's
``ActuationLimits`` and control period, and every controller is built for an :class:`EnvConfig` (the one
``make_agent`` passes), so a controller integrates over the env's period and never commands what the
actuator cannot follow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swingrl import spaces
from swingrl.sim.config import EnvConfig
from swingrl.sim.geometry import Geometry


@dataclass(frozen=True)
class GateConfig:
    """G's descent rule. Heights are the payload's underside above the floor (``HEIGHT_ERROR``).

    Descent runs at full speed until ``approach_height`` above the pin tops, slows to a hold at
    ``hover_height`` above them, and continues through the pin zone only while the payload is aligned within
    ``align_tolerance`` (well below the 7.5 mm clearance of L1–L5) and slower than ``speed_tolerance``; once the
    pins are ``inserted_depth`` inside the sockets nothing holds it any more.
    """

    descent_speed: float = 0.04  # m/s, v0: the nominal descent target is -v0
    pin_top_height: float = Geometry().pin_height  # m
    hover_height: float = 0.015  # m above the pin tops: hold here until aligned
    approach_height: float = 0.045  # m above the pin tops: slow down below this unless aligned
    inserted_depth: float = 0.005  # m below the pin tops: the pins are in, finish the descent
    align_full: float = 0.002  # m, payload xy error with full descent speed …
    align_tolerance: float = 0.004  # m, … falling linearly to no descent here
    speed_full: float = 0.005  # m/s, payload horizontal speed with full descent speed …
    speed_tolerance: float = 0.015  # m/s, … falling linearly to no descent here

    @property
    def max_descent(self) -> float:
        """Bound on the descent target: a vertical residual below v0 can at most double the descent speed."""
        return 2.0 * self.descent_speed


def clip(x: float, low: float, high: float) -> float:
    """``np.clip`` of one float, bit for bit (NaN and signed zeros included), without its call overhead: G runs
    twice per control step in every simulation of a trainer, where a dozen ``np.clip`` calls cost 5 % of it."""
    if x < low:
        x = low
    if x > high:
        x = high
    return x


def norm(x: float, y: float) -> float:
    """‖(x, y)‖ as ``np.linalg.norm`` gives it, bit for bit (``sqrt(v·v)``, summed in order), on plain floats."""
    return math.sqrt(x * x + y * y)


_HEIGHT = spaces.HEIGHT_ERROR.start
_PAYLOAD_X, _PAYLOAD_Y = spaces.PAYLOAD_OFFSET.start, spaces.PAYLOAD_OFFSET.start + 1
_RATE_X, _RATE_Y = spaces.SWING_RATE.start, spaces.SWING_RATE.start + 1
_EE_VX, _EE_VY = spaces.EE_VELOCITY.start, spaces.EE_VELOCITY.start + 1


def _floats(v) -> list[float]:
    return v.tolist() if isinstance(v, np.ndarray) else np.asarray(v, dtype=float).tolist()


def _ramp_down(x: float, full: float, zero: float) -> float:
    """1 for x <= full, 0 for x >= zero, linear in between."""
    return clip((zero - x) / (zero - full), 0.0, 1.0)


def payload_velocity(state: np.ndarray) -> np.ndarray:
    """v̂_pl,xy = ṙ + v_ee,xy (m/s)."""
    return state[spaces.SWING_RATE] + state[spaces.EE_VELOCITY][:2]


def descent_factor(cfg: GateConfig, state: np.ndarray, hover_height: float | None = None) -> float:
    """Fraction of the descent target G lets through, from height and alignment: 1 down to the approach height,
    falling to 0 at the hover height (``hover_height``: another than ``cfg``'s, for the descent envelope) unless the
    payload is aligned and still; 1 once the pins are in."""
    s = _floats(state)
    height = s[_HEIGHT] - cfg.pin_top_height  # underside above the pin tops
    if height < -cfg.inserted_depth:
        return 1.0
    hover = cfg.hover_height if hover_height is None else hover_height
    clear_above = clip((height - hover) / (cfg.approach_height - hover), 0.0, 1.0)
    error = norm(-s[_PAYLOAD_X], -s[_PAYLOAD_Y])  # ‖payload_error‖
    speed = norm(s[_RATE_X] + s[_EE_VX], s[_RATE_Y] + s[_EE_VY])  # ‖payload_velocity‖
    aligned = (_ramp_down(error, cfg.align_full, cfg.align_tolerance)
               * _ramp_down(speed, cfg.speed_full, cfg.speed_tolerance))
    return max(clear_above, aligned)


@dataclass(frozen=True)
class Gate:
    """G: the descent rule plus the speed and per-step change limits of the env it runs in."""

    rule: GateConfig
    max_speed_xy: float  # m/s per horizontal axis: the actuator's speed limit
    max_step: tuple[float, float, float]  # m/s per control step: the actuator's acceleration limits × period

    @classmethod
    def for_env(cls, env: EnvConfig = EnvConfig(), rule: GateConfig = GateConfig()) -> "Gate":
        limits = env.limits
        return cls(rule, limits.max_speed_xy, tuple(float(x) for x in limits.max_change(env.control_dt)))

    def __call__(self, target: np.ndarray, state: np.ndarray, prev_action: np.ndarray) -> np.ndarray:
        """G(target): saturate, gate the descent, then bound the change from the previous command.

        The vertical target is clipped to [-max_descent, 0] before the descent factor, so no residual can
        reverse the descent or bypass the gate; the bounded change keeps the command within what the actuator
        follows."""
        x, y, z = self.saturate(target)
        return self.limit_change(x, y, descent_factor(self.rule, state) * z, prev_action)

    def saturate(self, target: np.ndarray) -> tuple[float, float, float]:
        """The velocity target (3,) within the horizontal speed limit and [-max_descent, 0] (m/s)."""
        x, y, z = _velocity(target)
        speed = self.max_speed_xy
        return clip(x, -speed, speed), clip(y, -speed, speed), clip(z, -self.rule.max_descent, 0.0)

    def limit_change(self, x: float, y: float, z: float, prev_action: np.ndarray) -> np.ndarray:
        """The command (x, y, z) moved from ``prev_action`` by at most the actuator's change per control step."""
        (px, py, pz), (sx, sy, sz) = np.asarray(prev_action, dtype=float).tolist(), self.max_step
        return np.array([px + clip(x - px, -sx, sx), py + clip(y - py, -sy, sy), pz + clip(z - pz, -sz, sz)])


def _velocity(target: np.ndarray) -> list[float]:
    v = np.asarray(target, dtype=float).tolist()
    if len(v) != 3:
        raise ValueError(f"G takes a velocity target of 3 entries (m/s), got {len(v)}; a descent command is the "
                         "descent envelope's (agents.descent)")
    return v


def apply_gate(rule: GateConfig, target: np.ndarray, state: np.ndarray, prev_action: np.ndarray,
               env: EnvConfig = EnvConfig()) -> np.ndarray:
    """G(target) with the descent ``rule`` and the limits of ``env`` (default: the default env's)."""
    return Gate.for_env(env, rule)(target, state, prev_action)


def integrate(integral: tuple[float, float], error: tuple[float, float], dt: float,
              limit: float) -> tuple[float, float]:
    """∫e dt with its norm clamped to ``limit`` (anti-windup), on plain floats."""
    x, y = integral[0] + error[0] * dt, integral[1] + error[1] * dt
    length = norm(x, y)
    if length > limit:
        return x * (limit / length), y * (limit / length)
    return x, y


class GatedController:
    """A velocity target law followed by G; subclasses write ``target`` and extend ``reset``/``commit``.

    ``env`` is the configuration of the env the controller runs in: its control period and actuation limits."""

    def __init__(self, rule: GateConfig, env: EnvConfig = EnvConfig()):
        self.env_config, self.control_dt = env, env.control_dt
        self.G = Gate.for_env(env, rule)  # the paper's G, for this env
        self.gate_config = rule
        self.prev_action = np.zeros(3)

    def reset(self, obs: dict) -> None:
        self.prev_action = np.zeros(3)

    def gate(self, target: np.ndarray, state: np.ndarray, descent_command: float | None = None) -> np.ndarray:
        if descent_command is not None:
            raise ValueError("a descent command needs the descent envelope around the controller "
                             "(agents.descent.EnvelopeController: methods.assemble(envelope=...))")
        return self.G(target, state, self.prev_action)

    def commit(self, action: np.ndarray, state: np.ndarray) -> None:
        """The executed command (``Agent.finish``)."""
        self.prev_action = np.array(action, dtype=float)

    def state_dict(self) -> dict:
        return {"prev_action": self.prev_action.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.prev_action = np.array(state["prev_action"], dtype=float)


@dataclass(frozen=True)
class PriorConfig:
    """Gains of eq. (prior), tuned once and fixed for every level and method.

    Tuning (once, never on the evaluation episodes 0–255): the per-axis linearised loop — the pendulum of
    ``mpc.pendulum_axis_model``, one period of latency, G's speed and change limits, this law — for cable
    lengths 0.4/0.5/0.6 m, a 120 mm start offset, ±0.15 m/s swing speed, ±17 mm (2°) swing offset and a
    0 or 0.3 m/s² wind acceleration. Objective: worst plus mean time until the payload stays within 3 mm and
    8 mm/s for 1 s. A random search (250 draws) and Nelder–Mead refinement gave three optima; in MuJoCo
    (HoldLast) all three seated the tuning episodes 10000–10015 of L1 and L2, and on 10000–10031 of L3/L4 the
    kept one beat the runner-up (100/78 % vs 94/59 % strict); it was then rounded. Stability needs
    K_s (1 - K_v) > K_e in the delay-free loop; the latency asks for more margin than that.
    """

    k_e: float = 1.1  # 1/s, payload position error
    k_i: float = 0.07  # 1/s², integral of the error
    k_s: float = 2.4  # 1/s, swing offset r_ctrl - r̄_ctrl
    k_v: float = 0.4  # 1, payload velocity
    integral_limit: float = 0.05  # m·s
    swing_mean_time: float = 3.0  # s, time constant of the low-pass mean r̄_ctrl (> two swing periods)
    gate: GateConfig = field(default_factory=GateConfig)


class AntiSwingPrior(GatedController):
    """u_xy = K_e e + K_i ∫e dt + K_s (r_ctrl - r̄_ctrl) + K_v v̂_pl, u_z = -v0 (paper eq. prior).

    r_ctrl is measured against the end-effector position the prior has commanded (its own executed commands
    integrated from the measured start), which leads the measured one by the actuation latency; its low-pass
    mean r̄_ctrl absorbs quasi-static offsets such as the wind equilibrium.
    """

    def __init__(self, config: PriorConfig = PriorConfig(), env: EnvConfig = EnvConfig()):
        super().__init__(config.gate, env)
        self.config = config
        self.integral = np.zeros(2)
        self.ee_reference = np.zeros(2)
        self.swing_mean = np.zeros(2)

    def reset(self, obs: dict) -> None:
        super().reset(obs)
        self.integral = np.zeros(2)
        self.ee_reference = np.array(obs["proprio"][spaces.PROPRIO_EE_OFFSET], dtype=float)
        self.swing_mean = np.zeros(2)

    # target and commit write the law out per axis on plain floats (r_ctrl = p̂_pl,xy - p_ref_ee,xy): NumPy calls on
    # 2-vectors cost more than their arithmetic, and a trainer runs them in every simulation at every step.
    def target(self, state: np.ndarray, obs: dict) -> np.ndarray:
        c, s = self.config, _floats(state)
        (ix, iy), (rx, ry), (mx, my) = self.integral.tolist(), self.ee_reference.tolist(), self.swing_mean.tolist()
        px, py = s[_PAYLOAD_X], s[_PAYLOAD_Y]
        ux = c.k_e * -px + c.k_i * ix + c.k_s * ((px - rx) - mx) + c.k_v * (s[_RATE_X] + s[_EE_VX])
        uy = c.k_e * -py + c.k_i * iy + c.k_s * ((py - ry) - my) + c.k_v * (s[_RATE_Y] + s[_EE_VY])
        return np.array([ux, uy, -self.gate_config.descent_speed])

    def commit(self, action: np.ndarray, state: np.ndarray) -> None:
        dt, c, s, a = self.control_dt, self.config, _floats(state), _floats(action)
        (rx, ry), (mx, my) = self.ee_reference.tolist(), self.swing_mean.tolist()
        px, py = s[_PAYLOAD_X], s[_PAYLOAD_Y]
        self.integral = np.array(integrate(self.integral.tolist(), (-px, -py), dt, c.integral_limit))
        k = dt / c.swing_mean_time
        self.swing_mean = np.array([mx + k * ((px - rx) - mx), my + k * ((py - ry) - my)])
        self.ee_reference = np.array([rx + dt * a[0], ry + dt * a[1]])
        super().commit(action, state)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "integral": self.integral.copy(), "ee_reference": self.ee_reference.copy(),
                "swing_mean": self.swing_mean.copy()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.integral, self.ee_reference, self.swing_mean = (np.array(state[k], dtype=float)
                                                             for k in ("integral", "ee_reference", "swing_mean"))
