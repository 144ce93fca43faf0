"""The descent envelope (beyond the paper: ``swingrl-descent``; docs/storm.md): a gate of its own around the paper's G.

The paper's G holds the payload above the pins until it is aligned and still. In the gusts of L6 Storm that calm may
never come, so ``swingrl-descent``'s policy also outputs a descent command c ∈ [0, 1], and this gate lets c take the
payload down, but only inside a safety envelope on the estimate's forecast (:class:`DescentEnvelope`). It reuses G's
saturation and change limit (``prior.Gate``) and replaces only G's descent rule, and it keeps the one piece of
state that rule needs (:class:`DescentPhase`) in its own controller wrapper (:class:`EnvelopeController`), so the
paper's G and the controllers around it (prior, PID, MPC) stay pure functions of (target, ŝ_t, previous command).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from swingrl import spaces
from swingrl.agents.prior import Gate, GateConfig, GatedController, clip, descent_factor, norm
from swingrl.sim.config import EnvConfig

_HEIGHT = spaces.HEIGHT_ERROR.start
_PAYLOAD_X, _PAYLOAD_Y = spaces.PAYLOAD_OFFSET.start, spaces.PAYLOAD_OFFSET.start + 1
_RATE_X, _RATE_Y = spaces.SWING_RATE.start, spaces.SWING_RATE.start + 1
_EE_VX, _EE_VY = spaces.EE_VELOCITY.start, spaces.EE_VELOCITY.start + 1


@dataclass(frozen=True)
class DescentEnvelope:
    """Where and how a learned descent command c ∈ [0, 1] may take the payload down.

    *The forecast.* ``opens`` holds while the payload's forecast offset from the target, ‖p̂ + v̂ τ‖ for
    τ ∈ [0, ``forecast_time``] (ŝ_t's offset and velocity), stays within ``clearance − margin``; ‖p̂ + v̂ τ‖ is
    convex in τ, so its two ends bound it.

    *Patience.* For its first ``patience`` seconds below the approach height the gate is the paper's G and ignores
    the command: where the paper's gate seats the payload (calm air, L0–L5 mostly), nothing changes; only a payload G
    keeps waiting (the calm that never comes of L6) is handed to the envelope.

    *A committed descent.* Then the gate holds the payload at ``hover_height`` above the pin tops, climbing back to
    it at ``hold_gain`` times the shortfall when the payload is lower and G itself would not descend (a hold that
    only ever descends ratchets the payload down onto the pin tops on noisy estimates). A command c > ½ with the
    forecast open and the payload above the pin tops starts one descent at ``descent_speed`` straight through the
    pin zone; it turns back to the hold if the forecast leaves ``clearance + abort_slack`` before the pins are
    ``inserted_depth`` in (the hysteresis keeps the estimate's noise from stopping it half-way), and runs to the
    seat once they are. Where the forecast opens, c also raises G's descent factor to c. The height is ŝ_t's;
    ``swingrl-descent`` takes it from the end effector's kinematics (:mod:`swingrl.agents.height`), which the
    camera's σ of 4 mm could not give.

    The numbers were chosen on tuning episodes of L6 and L4 (``scripts/descent_ablation.py``; never on benchmark
    episodes). The command never exceeds G's own speed bound (``descent_speed`` ≤ ``GateConfig.max_descent``).
    """

    clearance: float = 0.0075  # m, the sockets' clearance on the rig (L1–L6)
    margin: float = 0.0025  # m, kept free for the estimate's error
    forecast_time: float = 0.4  # s, about the time from the hover height to the pins' entry, latency included
    patience: float = 3.0  # s below the approach height during which the gate is the paper's, the command ignored
    hover_height: float = 0.005  # m above the pin tops: where the payload then waits for a descent
    descent_speed: float = 0.08  # m/s, a committed descent (G's bound, 2 v0)
    abort_slack: float = 0.003  # m beyond the clearance: a committed descent above the pins turns back here
    hold_gain: float = 2.0  # 1/s, the hold's climb rate per metre below the hover height (at most 20 mm/s: below the
    # pins' entry G descends)

    def forecast_offset(self, error_x: float, error_y: float, speed_x: float, speed_y: float) -> float:
        """max over τ ∈ [0, forecast_time] of ‖p̂ + v̂ τ‖ (m), from the payload error (m) and velocity (m/s)."""
        t = self.forecast_time
        return max(norm(error_x, error_y), norm(error_x + speed_x * t, error_y + speed_y * t))

    def opens(self, error_x: float, error_y: float, speed_x: float, speed_y: float) -> bool:
        """Whether a descent command may act with this payload error (m) and velocity (m/s)."""
        return self.forecast_offset(error_x, error_y, speed_x, speed_y) <= self.clearance - self.margin


class DescentPhase(NamedTuple):
    """Where a descent command stands: control steps below the approach height so far (the envelope acts after its
    ``patience``) and control steps of the committed descent running (0: none)."""

    waited: int = 0
    descending: int = 0


def _payload(state: np.ndarray) -> tuple[float, float, float, float, float]:
    """(height above the floor, payload offset x, y, payload velocity x, y) of ŝ_t, as plain floats."""
    s = state.tolist() if isinstance(state, np.ndarray) else np.asarray(state, dtype=float).tolist()
    return s[_HEIGHT], s[_PAYLOAD_X], s[_PAYLOAD_Y], s[_RATE_X] + s[_EE_VX], s[_RATE_Y] + s[_EE_VY]


def envelope_descent_factor(rule: GateConfig, envelope: DescentEnvelope, state: np.ndarray,
                            descent_command: float) -> float:
    """G's descent factor slowing to a hold at the envelope's hover height (not G's), raised to the command c where
    the envelope's forecast opens below the approach height."""
    factor = descent_factor(rule, state, hover_height=envelope.hover_height)
    height, px, py, vx, vy = _payload(state)
    if factor < 1.0 and height - rule.pin_top_height < rule.approach_height and envelope.opens(px, py, vx, vy):
        factor = max(factor, clip(descent_command, 0.0, 1.0))
    return factor


def committed_descent(rule: GateConfig, envelope: DescentEnvelope, state: np.ndarray, descent_command: float,
                      z: float, descent_steps: int) -> tuple[float, int]:
    """The vertical target below the approach height under a descent command, from the factor-gated ``z``, and the
    control steps the committed descent will have run after this step (0: none runs); ``descent_steps``: those it
    had run before it."""
    height, px, py, vx, vy = _payload(state)
    height -= rule.pin_top_height
    offset = envelope.forecast_offset(px, py, vx, vy)
    if descent_steps == 0:
        starts = descent_command > 0.5 and height > 0.0 and offset <= envelope.clearance - envelope.margin
        descent_steps = int(starts)
    elif height >= -rule.inserted_depth and offset > envelope.clearance + envelope.abort_slack:
        descent_steps = 0  # the pins are not in and the payload is heading off: back to the hold
    else:
        descent_steps += 1
    if descent_steps:
        return -envelope.descent_speed, descent_steps
    if height < envelope.hover_height and z >= 0.0:  # below the hover height and G would not descend: climb back
        return envelope.hold_gain * (envelope.hover_height - height), 0
    return z, 0


@dataclass(frozen=True)
class EnvelopeGate:
    """G with its descent rule replaced, under a descent command, by the envelope's (G's saturation and change limit
    are kept, so the command never leaves what G allows)."""

    gate: Gate  # the paper's G for the env
    envelope: DescentEnvelope
    control_dt: float  # s, the period the patience counts in

    @classmethod
    def for_env(cls, env: EnvConfig = EnvConfig(), rule: GateConfig = GateConfig(),
                envelope: DescentEnvelope = DescentEnvelope()) -> "EnvelopeGate":
        return cls.around(Gate.for_env(env, rule), envelope, env.control_dt)

    @classmethod
    def around(cls, gate: Gate, envelope: DescentEnvelope, control_dt: float) -> "EnvelopeGate":
        if envelope.descent_speed > gate.rule.max_descent:
            raise ValueError(f"the envelope's descent speed {envelope.descent_speed} m/s exceeds G's bound "
                             f"{gate.rule.max_descent} m/s")
        return cls(gate, envelope, control_dt)

    def __call__(self, target: np.ndarray, descent_command: float, state: np.ndarray, prev_action: np.ndarray,
                 phase: DescentPhase = DescentPhase()) -> tuple[np.ndarray, DescentPhase]:
        """The command for a velocity target (3,) and a descent command c, and the phase after it (``phase``: before
        it). Only the hold may climb, back to the envelope's hover height."""
        rule = self.gate.rule
        x, y, z = self.gate.saturate(target)
        below_approach = _payload(state)[0] - rule.pin_top_height < rule.approach_height
        phase = DescentPhase(phase.waited + 1, phase.descending) if below_approach else DescentPhase()
        if phase.waited * self.control_dt > self.envelope.patience:  # the paper's G until then
            z = envelope_descent_factor(rule, self.envelope, state, descent_command) * z
            z, descending = committed_descent(rule, self.envelope, state, descent_command, z, phase.descending)
            phase = phase._replace(descending=descending)
        else:
            z = descent_factor(rule, state) * z
        return self.gate.limit_change(x, y, z, prev_action), phase


class EnvelopeController:
    """A gated controller (prior, PID, MPC) whose gate, for a target with a descent command, is the envelope's
    (Controller protocol). The target law, its state and the previous command stay the inner controller's; the
    envelope's :class:`DescentPhase` is this wrapper's."""

    def __init__(self, controller: GatedController, envelope: DescentEnvelope = DescentEnvelope()):
        self.controller = controller
        self.envelope_gate = EnvelopeGate.around(controller.G, envelope, controller.control_dt)
        self.phase = DescentPhase()
        self._gated_phase = DescentPhase()  # … after the command of the last gate() call

    @property
    def envelope(self) -> DescentEnvelope:
        return self.envelope_gate.envelope

    @property
    def env_config(self) -> EnvConfig:
        return self.controller.env_config

    @property
    def config(self):
        """The inner controller's gains (what a deployment bundle records)."""
        return self.controller.config

    def reset(self, obs: dict) -> None:
        self.controller.reset(obs)
        self.phase = self._gated_phase = DescentPhase()

    def target(self, state: np.ndarray, obs: dict) -> np.ndarray:
        return self.controller.target(state, obs)

    def gate(self, target: np.ndarray, state: np.ndarray, descent_command: float | None = None) -> np.ndarray:
        """G(target) for a plain velocity target (the wait starts afresh), the envelope's gate under a command."""
        if descent_command is None:
            self._gated_phase = DescentPhase()
            return self.controller.gate(target, state)
        action, self._gated_phase = self.envelope_gate(target, descent_command, state, self.controller.prev_action,
                                                       self.phase)
        return action

    def commit(self, action: np.ndarray, state: np.ndarray) -> None:
        """The executed command, which is always that of the last gate() call (``Agent.finish``)."""
        self.controller.commit(action, state)
        self.phase = self._gated_phase

    def state_dict(self) -> dict:
        return {"controller": self.controller.state_dict(), "phase": list(self.phase),
                "gated_phase": list(self._gated_phase)}

    def load_state_dict(self, state: dict) -> None:
        self.controller.load_state_dict(state["controller"])
        self.phase, self._gated_phase = (DescentPhase(*(int(x) for x in state[k])) for k in ("phase", "gated_phase"))
