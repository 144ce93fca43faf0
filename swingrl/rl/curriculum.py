"""The two-stage training schedule (paper Table "Two-stage training schedule") as data, and its performance gate.

A :class:`Stage` is a frozen row: its step budget, the distribution of the training episodes at the start and
at the end of its within-stage ramp, and what the learner uses (world model, asymmetric critic). The ramp
position p ∈ [0, 1] moves in ``PromotionGate.increments`` equal steps, and only when the gate passes: the strict
success rate over the last ``window`` training episodes finished since the previous advance is at least
``threshold``. (The episodes still running at an advance finish after it, so up to ``num_envs`` of a window's
first episodes began at the previous, easier position; the shipped runs were trained so, and filtering them by
their level is left for a retraining of all the policies, so that they stay comparable.) :func:`stage_level`
turns (stage, p) into an ordinary :class:`~swingrl.levels.Level`, so the simulator knows nothing about curricula.
Every advance is logged by the trainer (``gate_history``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from swingrl.levels import LEVELS, NOMINAL_CABLE_LENGTH, NOMINAL_PAYLOAD_MASS, ChannelSpec, Level

Band = tuple[float, float]


def _lerp(a: float, b: float, p: float) -> float:
    return a + (b - a) * p


def _lerp_band(start: Band, end: Band, p: float) -> Band:
    return (_lerp(start[0], end[0], p), _lerp(start[1], end[1], p))


@dataclass(frozen=True)
class Stage:
    """One row of the schedule. Bands are (low, high), uniform per episode; ``*_start`` → ``*_end`` over the ramp."""

    name: str
    steps: int  # environment steps (all simulations together)
    wind_start: Band  # m/s, mean-wind band
    wind_end: Band
    cable_length_start: Band  # m
    cable_length_end: Band
    payload_mass_start: Band  # kg
    payload_mass_end: Band
    start_offset_start: float  # m, largest start distance from the target
    start_offset_end: float
    max_delay_start: int  # control periods: delays drawn from {0 … max_delay}
    max_delay_end: int
    loss_start: float  # stationary frame-loss rate
    loss_end: float
    noise: float  # camera noise (fraction of each entry's scale)
    world_model: bool  # the actor (and prior) see the world model's estimate, trained online
    asymmetric_critic: bool  # the critic also sees the privileged state, the frame age and a zero-age flag
    turbulence_start: Band = (0.0, 0.0)  # Kaimal turbulence intensity band (beyond the paper: stage 3 only)
    turbulence_end: Band = (0.0, 0.0)
    promotion_threshold: float | None = None  # the gate's strict success rate for this stage (None: the gate's)


_DIVERSE = LEVELS["L1"]  # 10-link cables, 7.5 mm clearance, L1's start speed and tilt ranges
_NOMINAL_LENGTH = (NOMINAL_CABLE_LENGTH, NOMINAL_CABLE_LENGTH)  # the rig's cable and payload, no spread
_NOMINAL_MASS = (NOMINAL_PAYLOAD_MASS, NOMINAL_PAYLOAD_MASS)

STAGE1 = Stage(  # zero-delay, loss-free channel, no world model, symmetric critic; widen physics and wind
    name="stage1", steps=1_200_000,
    wind_start=(0.0, 0.5), wind_end=(0.0, 10.0),
    cable_length_start=_NOMINAL_LENGTH, cable_length_end=_DIVERSE.cable_length,
    payload_mass_start=_NOMINAL_MASS, payload_mass_end=_DIVERSE.payload_mass,
    start_offset_start=0.010, start_offset_end=_DIVERSE.start_offset[1],
    max_delay_start=0, max_delay_end=0, loss_start=0.0, loss_end=0.0, noise=0.0,
    world_model=False, asymmetric_critic=False,
)
STAGE2 = Stage(  # L4's wind and physics; delay and loss ramped in; world model online; asymmetric critic
    name="stage2", steps=800_000,
    wind_start=LEVELS["L4"].wind_speed, wind_end=LEVELS["L4"].wind_speed,
    cable_length_start=_DIVERSE.cable_length, cable_length_end=_DIVERSE.cable_length,
    payload_mass_start=_DIVERSE.payload_mass, payload_mass_end=_DIVERSE.payload_mass,
    start_offset_start=_DIVERSE.start_offset[1], start_offset_end=_DIVERSE.start_offset[1],
    max_delay_start=0, max_delay_end=max(LEVELS["L4"].channel.delays),
    loss_start=0.0, loss_end=LEVELS["L4"].channel.loss_rate[1], noise=LEVELS["L4"].channel.noise,
    world_model=True, asymmetric_critic=True,
)
# Paper Table III(a) "w/o curriculum": stage 1 on its endpoint distribution, whose mean wind the paper's Sec. IV-E
# gives as 0–8 m/s (uniform), although the ramp's own end (tab:stages) is 0–10 m/s: we follow Sec. IV-E.
STAGE1_NO_CURRICULUM = Stage(
    name="stage1-flat", steps=STAGE1.steps,
    wind_start=(0.0, 8.0), wind_end=(0.0, 8.0),
    cable_length_start=_DIVERSE.cable_length, cable_length_end=_DIVERSE.cable_length,
    payload_mass_start=_DIVERSE.payload_mass, payload_mass_end=_DIVERSE.payload_mass,
    start_offset_start=_DIVERSE.start_offset[1], start_offset_end=_DIVERSE.start_offset[1],
    max_delay_start=0, max_delay_end=0, loss_start=0.0, loss_end=0.0, noise=0.0,
    world_model=False, asymmetric_critic=False,
)
# Beyond the paper (swingrl-descent): from L4 to L6 "Storm" — the mean wind band moves up to 6–10 m/s while the
# Kaimal turbulence grows from none to L6's intensity band. It starts from the end of stage 2 (the swingrl
# artifact), so its first position is stage 2's end point. L6 seats well under 80 % strictly for every method,
# so its ramp advances at a 40 % rolling strict success: at 80 % it would stall near the start and never reach L6.
STAGE3 = Stage(
    name="stage3-storm", steps=600_000,
    wind_start=LEVELS["L4"].wind_speed, wind_end=LEVELS["L6"].wind_speed,
    cable_length_start=_DIVERSE.cable_length, cable_length_end=_DIVERSE.cable_length,
    payload_mass_start=_DIVERSE.payload_mass, payload_mass_end=_DIVERSE.payload_mass,
    start_offset_start=_DIVERSE.start_offset[1], start_offset_end=_DIVERSE.start_offset[1],
    max_delay_start=max(LEVELS["L4"].channel.delays), max_delay_end=max(LEVELS["L6"].channel.delays),
    loss_start=LEVELS["L4"].channel.loss_rate[1], loss_end=LEVELS["L6"].channel.loss_rate[1],
    noise=LEVELS["L6"].channel.noise, world_model=True, asymmetric_critic=True,
    turbulence_start=(0.0, 0.0), turbulence_end=LEVELS["L6"].turbulence, promotion_threshold=0.4,
)
SCHEDULES = {"curriculum": (STAGE1, STAGE2), "no-curriculum": (STAGE1_NO_CURRICULUM, STAGE2),
             "descent": (STAGE1, STAGE2, STAGE3)}


def stage_level(stage: Stage, position: float) -> Level:
    """The training level of ``stage`` at ramp position ``position`` ∈ [0, 1] (an ordinary Level).

    The start speed and tilt grow with the start offset (L1's 0.15 m/s and 2° at the full 120 mm), and the cable
    damping and link-mass spreads with the cable-length band (L1's ±20 % / ±10 % at the full 0.40–0.60 m)."""
    p = min(max(float(position), 0.0), 1.0)
    offset = _lerp(stage.start_offset_start, stage.start_offset_end, p)
    spread = offset / _DIVERSE.start_offset[1]
    cable_length = _lerp_band(stage.cable_length_start, stage.cable_length_end, p)
    diversity = (cable_length[1] - cable_length[0]) / (_DIVERSE.cable_length[1] - _DIVERSE.cable_length[0])
    wind = _lerp_band(stage.wind_start, stage.wind_end, p)
    max_delay = int(round(_lerp(stage.max_delay_start, stage.max_delay_end, p)))
    loss = _lerp(stage.loss_start, stage.loss_end, p)
    return Level(
        name=f"{stage.name}@{p:.2f}", title=f"training, {stage.name} at ramp position {p:.2f}",
        cable_links=_DIVERSE.cable_links, clearance=_DIVERSE.clearance,
        start_offset=(0.0, offset),
        start_speed=(0.0, _DIVERSE.start_speed[1] * spread), start_tilt=(0.0, _DIVERSE.start_tilt[1] * spread),
        wind_speed=wind, gusts=wind[1] > 0.0,
        cable_length=cable_length,
        payload_mass=_lerp_band(stage.payload_mass_start, stage.payload_mass_end, p),
        damping_spread=_DIVERSE.damping_spread * diversity, link_mass_spread=_DIVERSE.link_mass_spread * diversity,
        channel=ChannelSpec(noise=stage.noise, delays=tuple(range(max_delay + 1)), loss_rate=(loss, loss)),
        family=f"train-{stage.name}",  # training episodes never share draws with a benchmark level
        turbulence=_lerp_band(stage.turbulence_start, stage.turbulence_end, p),
    )


@dataclass(frozen=True)
class PromotionGate:
    """The performance gate of the ramps: advance by 1/increments when the rolling strict success passes (not the
    prior's descent gate G, `swingrl.agents.prior.GateConfig`)."""

    window: int = 64  # training episodes finished since the last advance that the rate is taken over
    threshold: float = 0.8  # strict success rate needed to advance
    increments: int = 10  # ramp positions 0, 1/increments, … 1


@dataclass
class Curriculum:
    """Where training is in the schedule: the stage, its ramp position, and the episodes since the last advance."""

    stages: tuple[Stage, ...]
    promotion: PromotionGate = field(default_factory=PromotionGate)
    stage_index: int = 0
    position_index: int = 0
    stage_steps: int = 0  # environment steps spent in the current stage
    history: list[dict] = field(default_factory=list)  # every advance: step, stage, position, success rate
    _outcomes: deque = field(default_factory=deque)

    @classmethod
    def continued(cls, stages: tuple[Stage, ...], promotion: PromotionGate, finished: int,
                  history: list[dict]) -> "Curriculum":
        """The schedule with its first ``finished`` stages run by another training run, whose gate ``history`` it
        goes on from (swingrl-descent's stage 3 after a swingrl policy's stages 1–2)."""
        if not 0 < finished < len(stages):
            raise ValueError(f"a continued schedule starts after 1 … {len(stages) - 1} finished stages, got "
                             f"{finished}")
        return cls(stages, promotion, stage_index=finished, history=list(history))

    @property
    def stage(self) -> Stage:
        return self.stages[self.stage_index]

    @property
    def position(self) -> float:
        return self.position_index / self.promotion.increments

    @property
    def finished(self) -> bool:
        return self.stage_index == len(self.stages) - 1 and self.stage_steps >= self.stage.steps

    def level(self) -> Level:
        return stage_level(self.stage, self.position)

    def rolling_success(self) -> float | None:
        """Strict success over the last ``window`` episodes finished since the last advance (None until there are
        that many)."""
        if len(self._outcomes) < self.promotion.window:
            return None
        return sum(self._outcomes) / len(self._outcomes)

    def record_episode(self, strict_success: bool, total_steps: int) -> bool:
        """Count a finished training episode; True when the ramp advanced (the caller switches the level)."""
        self._outcomes.append(bool(strict_success))
        while len(self._outcomes) > self.promotion.window:
            self._outcomes.popleft()
        rate = self.rolling_success()
        threshold = self.stage.promotion_threshold
        threshold = self.promotion.threshold if threshold is None else threshold
        if rate is None or rate < threshold or self.position_index >= self.promotion.increments:
            return False
        self.position_index += 1
        self._outcomes.clear()
        self.history.append({"step": total_steps, "stage": self.stage.name, "position": self.position,
                             "success_rate": round(rate, 4), "event": "advance"})
        return True

    def add_steps(self, steps: int, total_steps: int) -> bool:
        """Count environment steps; True when the stage budget ran out and the next stage began."""
        self.stage_steps += steps
        if self.stage_steps < self.stage.steps or self.stage_index == len(self.stages) - 1:
            return False
        self.history.append({"step": total_steps, "stage": self.stage.name, "position": self.position,
                             "success_rate": self.rolling_success(), "event": "stage end"})
        self.stage_index += 1
        self.position_index, self.stage_steps = 0, 0
        self._outcomes.clear()
        return True

    def state_dict(self) -> dict:
        return {"stage_index": self.stage_index, "position_index": self.position_index,
                "stage_steps": self.stage_steps, "history": list(self.history), "outcomes": list(self._outcomes)}

    def load_state_dict(self, state: dict) -> None:
        self.stage_index, self.position_index = int(state["stage_index"]), int(state["position_index"])
        self.stage_steps, self.history = int(state["stage_steps"]), list(state["history"])
        self._outcomes = deque(bool(x) for x in state["outcomes"])
