"""The hoisting task over N simulations at once: actuation, physics, task state, outcome, channel.

``HoistCore`` is the one implementation behind both :class:`swingrl.sim.env.HoistEnv` (N = 1) and
:class:`swingrl.sim.vector.HoistVectorEnv`. Physics runs in a ``mujoco.batch.Batch``: each simulation has
its own compiled model (cable length, masses and damping differ per episode) and one ``rollout`` call
advances all of them by a control period on a C++ thread pool, recording the pin-contact sensors in every
substep. Everything else is vectorised NumPy over the N simulations; per-episode randomness was drawn by
the scenario at reset, so a step never touches a random generator.

One control step (0.1 s) for simulation i:
  1. the velocity command is clipped to the limits and queued (one period of actuation latency);
  2. the command leaving the queue is rate-limited (acceleration limits) and written to the servos;
  3. wind for this step is written to the model; physics advances ``substeps`` substeps;
  4. the true 15-D task state, seating, premature contact and failure conditions are evaluated;
  5. the camera channel captures frame t and delivers the newest received frame (its capture step c_t was
     drawn with the episode's channel at reset, eq. 1).

At N = 1 a NumPy call costs more than the numbers it moves, so the task logic is written as few calls on
(N, ·) arrays as reads clearly; ``benchmarks/sim_speed.py`` measures what it adds to the physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import mujoco.batch
import numpy as np

from swingrl import spaces
from swingrl.levels import Level
from swingrl.sim.end_effector import EndEffector, SlideGantry
from swingrl.sim.model import GRAVITY, PhysicsOptions, build_model
from swingrl.sim.scenario import Scenario

FAILURES = ("timeout", "resting_on_pin", "excessive_tilt", "workspace_exit", "simulator_unstable")
FAILURE_NAMES = np.array((None,) + FAILURES, dtype=object)  # indexed by the failure code of HoistCore._evaluate
_CODE = {name: code for code, name in enumerate(FAILURE_NAMES) if name is not None}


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


@dataclass(frozen=True)
class OutcomeConfig:
    """Seating and failure thresholds."""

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
    """Bounded shaping (swing, alignment) and terminal terms; no success bonus after premature contact."""

    alignment: float = 0.05  # max reward per step for payload xy error 0 (linear to 0 at alignment_scale)
    alignment_scale: float = 0.05  # m
    swing: float = 0.05  # max penalty per step for swing angle >= swing_scale
    swing_scale: float = 0.0873  # rad (5°)
    success: float = 10.0  # strict success
    failure: float = -5.0  # any failure but timeout
    timeout: float = -5.0


@dataclass(frozen=True)
class EnvConfig:
    control_dt: float = 0.1  # s, 10 Hz
    episode_steps: int = 300  # 30 s timeout
    physics: PhysicsOptions = field(default_factory=PhysicsOptions)
    limits: ActuationLimits = field(default_factory=ActuationLimits)
    outcome: OutcomeConfig = field(default_factory=OutcomeConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    @property
    def substeps(self) -> int:
        n = int(round(self.control_dt / self.physics.timestep))
        if n < 1 or abs(n * self.physics.timestep - self.control_dt) > 1e-9:
            raise ValueError(f"control_dt {self.control_dt} is not a multiple of timestep {self.physics.timestep}")
        return n


def _tilt_yaw(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tilt (angle of body z from world z) and yaw of (N, 4) wxyz unit quaternions."""
    w, x, y, z = quat.T
    sq = quat * quat
    tilt = np.arccos(np.maximum(1.0 - 2.0 * (sq[:, 1] + sq[:, 2]), -1.0))  # R[2, 2] = 1 - 2(x² + y²) <= 1
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (sq[:, 2] + sq[:, 3]))  # atan2(R[1, 0], R[0, 0])
    return tilt, yaw


class HoistCore:
    """N hoisting simulations of one level structure (same cable link count)."""

    def __init__(self, num_sims: int, config: EnvConfig = EnvConfig(), nthread: int = 1):
        if num_sims < 1:
            raise ValueError(f"num_sims must be >= 1, got {num_sims}")
        self.n = int(num_sims)
        self.config = config
        self.nthread = int(nthread)
        self.substeps = config.substeps
        self.horizon = config.episode_steps
        self.batch: mujoco.batch.Batch | None = None
        self.models: list[mujoco.MjModel | None] = [None] * self.n
        self._model_wind: list[np.ndarray | None] = [None] * self.n  # views of each model's opt.wind
        self._structure: tuple | None = None
        n, T = self.n, self.horizon
        self.t = np.zeros(n, dtype=np.int64)
        self.capture = np.zeros(n, dtype=np.int64)  # c_t of the newest received frame
        self.capture_table = np.zeros((n, T + 1), dtype=np.int64)  # c_t of every step, drawn at reset
        self.frames = np.zeros((n, T + 1, spaces.STATE_DIM))  # captured camera frames (with noise)
        self.noise = np.zeros((n, T + 1, spaces.STATE_DIM))
        self.wind = np.zeros((n, T + 1, 2))
        self.entry_limit = np.zeros(n)  # clearance + entry tolerance (m)
        self.min_cable_room = np.zeros(n)  # end-effector closer than this above the payload: slack cables (m)
        lat = config.limits.latency_steps
        self.queue = np.zeros((n, max(lat, 0), 3))
        self.v_cmd = np.zeros((n, 3))
        self.state = np.zeros((n, spaces.STATE_DIM))
        self.cable_room = np.zeros(n)  # end-effector plate bottom above the payload top (m)
        self.premature_contact = np.zeros(n, dtype=bool)
        self.rest_count = np.zeros(n, dtype=np.int64)
        self.done = np.ones(n, dtype=bool)
        self._all_ids = np.arange(n)
        self.context = np.zeros((n, spaces.CONTEXT_DIM))  # ξ = [L, m, w_x, w_y] at each simulation's current step
        self._half_mass, self._mgl = np.zeros(n), np.zeros(n)  # ½m and mgL, for the swing energy
        self._max_speed, self._min_speed = config.limits.max_speed, -config.limits.max_speed
        self._max_dv = config.limits.max_accel * config.control_dt
        self._min_dv = -self._max_dv
        # A simulation that MuJoCo stops mid-rollout (its warning counters rose) advanced less than a period.
        self._min_elapsed = config.control_dt - 0.5 * config.physics.timestep
        rw = config.reward
        self._terminal_reward = np.full(len(FAILURE_NAMES), rw.failure)  # by failure code
        self._terminal_reward[0], self._terminal_reward[_CODE["timeout"]] = 0.0, rw.timeout

    # ------------------------------------------------------------------ reset
    def reset(self, ids, scenarios: list[Scenario]) -> None:
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        for i, scen in zip(ids, scenarios):
            model = build_model(scen.physical, self.config.physics)
            self._check_structure(model, scen.level)
            self.models[i] = model
            self._model_wind[i] = model.opt.wind
        if self.batch is None:
            self.batch = mujoco.batch.Batch(self.models[ids[0]], nsim=self.n, nthread=self.nthread)
            self._bind()
        self.batch.set_models([m if m is not None else self.models[ids[0]] for m in self.models])
        self.batch.reset(ids, keyframe=0, stage=mujoco.mjtStage.mjSTAGE_NONE)  # "home"; the start state follows
        oc, T = self.config.outcome, self.horizon
        for i, scen in zip(ids, scenarios):
            qpos, qvel, act = _initial_state(self.models[i], scen, self._adr, self.end_effector)
            self._qpos[i], self._qvel[i], self._act[i] = qpos, qvel, act
            self._ctrl[i] = 0.0
            self.capture_table[i] = scen.channel_draws.capture[: T + 1]
            self.noise[i] = scen.channel_draws.noise[: T + 1]
            self.wind[i] = scen.wind_xy[: T + 1]
            length, mass = scen.physical.cable_length, scen.physical.payload_mass
            self.entry_limit[i] = scen.physical.clearance + oc.entry_tolerance
            self.min_cable_room[i] = oc.min_cable_height * length
            self.context[i] = [length, mass, *scen.wind_xy[0]]
            self._half_mass[i], self._mgl[i] = 0.5 * mass, mass * GRAVITY * length
        self.t[ids] = 0
        self.capture[ids] = 0
        self.queue[ids] = 0.0
        self.v_cmd[ids] = 0.0
        self.premature_contact[ids] = False
        self.rest_count[ids] = 0
        self.done[ids] = False
        self.state[ids], self.cable_room[ids] = self._task_state(ids)
        self.frames[ids] = 0.0
        self.frames[ids, 0] = self.state[ids] + self.noise[ids, 0]

    def _check_structure(self, model: mujoco.MjModel, level: Level) -> None:
        structure = (model.nq, model.nv, model.na, model.nsensordata, model.ngeom, model.nbody)
        if self._structure is None:
            self._structure = structure
            self._adr = _Addresses(model)
            self.end_effector: EndEffector = SlideGantry(model)
        elif structure != self._structure:
            raise ValueError(
                f"level {level.name} has a different model structure from the other simulations in this batch "
                f"(cable links differ); use one HoistCore per cable-link count")

    def _bind(self) -> None:
        b = self.batch
        self._qpos, self._qvel, self._act, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("act"), b.bind("ctrl")
        self._time = b.bind("time")

    # ------------------------------------------------------------------ step
    def _select(self, ids) -> tuple[np.ndarray, slice | np.ndarray]:
        """(ids, selector): a plain slice when all simulations step together, which NumPy indexes without copies."""
        if ids is None:
            return self._all_ids, slice(None)
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        full = len(ids) == self.n and np.array_equal(ids, self._all_ids)
        return ids, (slice(None) if full else ids)

    def step(self, actions: np.ndarray, ids=None) -> dict:
        """Advance the simulations ``ids`` (default: all) by one control step; returns per-id results."""
        ids, sel = self._select(ids)
        everyone = isinstance(sel, slice)
        actions = validate_actions(actions, len(ids))
        if np.count_nonzero(self.done[sel]):  # (count_nonzero costs a third of .any() on small arrays)
            raise RuntimeError("step() called on a finished episode; call reset() first")
        commanded = np.minimum(np.maximum(actions, self._min_speed), self._max_speed)
        queue = self.queue
        if queue.shape[1]:  # actuation latency: the command leaving the queue is executed now
            applied = queue[sel, 0].copy()
            if queue.shape[1] > 1:
                queue[sel, :-1] = queue[sel, 1:]
            queue[sel, -1] = commanded
        else:
            applied = commanded
        v_prev = self.v_cmd[sel]
        v = v_prev + np.minimum(np.maximum(applied - v_prev, self._min_dv), self._max_dv)
        self.v_cmd[sel] = v
        ctrl = self._ctrl[sel]  # a view for a slice, a copy for fancy ids
        self.end_effector.command(ctrl, v)
        if not everyone:
            self._ctrl[sel] = ctrl
        t = self.t[sel]
        for i, w in zip(ids, self.wind[ids, t]):  # the wind of this control period
            self._model_wind[i][:2] = w

        time_before = self._time[sel].copy()
        try:
            sensordata = self.batch.rollout(self.substeps, record=("sensordata",),
                                            ids=None if everyone else ids)["sensordata"]
            unstable = self._time[sel] - time_before < self._min_elapsed
        except mujoco.batch.SimulationError as err:  # MuJoCo raised in some simulations: those are unstable
            sensordata = np.zeros((len(ids), self.substeps, self._adr.nsensordata))
            unstable = np.isin(ids, np.asarray(err.ids)) | (self._time[sel] - time_before < self._min_elapsed)
        t = t + 1
        self.t[sel] = t
        self.context[sel, 2:] = self.wind[ids, t]
        return self._evaluate(ids, sel, t, sensordata, unstable)

    def _evaluate(self, ids, sel, t, sensordata, unstable) -> dict:
        oc, a = self.config.outcome, self._adr
        # A NaN speed fails the comparison too; finite speeds keep qpos finite over one period.
        unstable |= ~(np.abs(self._qvel[sel]).max(axis=1) <= oc.max_speed)
        state, cable_room = self._task_state(sel)
        if np.count_nonzero(unstable):  # keep the last good state on blow-up, so no NaN reaches metrics
            state[unstable], cable_room[unstable] = self.state[sel][unstable], self.cable_room[sel][unstable]
            sensordata = np.where(unstable[:, None, None], 0.0, sensordata)
        self.state[sel], self.cable_room[sel] = state, cable_room
        n_ids = len(ids)

        # Pins: contact and entry in every substep (sensor layout: 4 contact flags, then 4 relative positions).
        # Most steps are far above the pins with no contact at all, so the per-substep entry test runs only
        # when a pin touches the payload somewhere or a payload is low enough to be seated.
        contact = sensordata[:, :, a.contact] > 0  # (n, K, 4)
        low = state[:, spaces.HEIGHT_ERROR.start] <= oc.seat_height_tolerance
        tilt = state[:, spaces.TILT.start]
        if np.count_nonzero(contact) or np.count_nonzero(low):
            rel = sensordata[:, :, a.socket_rel].reshape(n_ids, self.substeps, 4, 3)
            limit = self.entry_limit[sel][:, None, None]
            entered = (rel[..., 2] < -oc.entry_depth) & (np.abs(rel[..., 0]) <= limit) & (np.abs(rel[..., 1]) <= limit)
            touching_unentered = contact & ~entered
            self.premature_contact[sel] |= touching_unentered.any(axis=(1, 2))
            rest = np.where(touching_unentered[:, -1].any(axis=1), self.rest_count[sel] + 1, 0)
            seated = low & entered[:, -1].all(axis=1) & (tilt <= oc.seat_max_tilt) & ~unstable
        else:
            rest, seated = np.zeros(n_ids, dtype=np.int64), np.zeros(n_ids, dtype=bool)
        self.rest_count[sel] = rest

        theta, energy = self.swing_metrics(sel, state)
        payload_dist = np.hypot(state[:, spaces.PAYLOAD_OFFSET.start], state[:, spaces.PAYLOAD_OFFSET.start + 1])
        ee_dist = np.hypot(state[:, spaces.EE_OFFSET.start], state[:, spaces.EE_OFFSET.start + 1])
        # Failure codes, later ones take precedence; 0 means none (index into FAILURE_NAMES).
        code = np.zeros(n_ids, dtype=np.int64)
        code[t >= self.horizon] = _CODE["timeout"]
        code[rest >= oc.rest_on_pin_steps] = _CODE["resting_on_pin"]
        code[(np.maximum(payload_dist, ee_dist) > oc.workspace_radius)
             | (cable_room < self.min_cable_room[sel])] = _CODE["workspace_exit"]
        code[tilt > oc.max_tilt] = _CODE["excessive_tilt"]
        code[seated] = 0
        code[unstable] = _CODE["simulator_unstable"]
        truncated = code == _CODE["timeout"]
        ended = seated | (code > 0)
        terminated = ended & ~truncated
        self.done[sel] = ended

        # Camera channel: capture frame t, deliver the newest received one.
        self.frames[ids, t] = state + self.noise[ids, t]
        self.capture[sel] = self.capture_table[ids, t]

        rw = self.config.reward
        strict = seated & ~self.premature_contact[sel]
        reward = (rw.alignment * (1.0 - np.minimum(payload_dist / rw.alignment_scale, 1.0))
                  - rw.swing * np.minimum(theta / rw.swing_scale, 1.0)
                  + rw.success * strict + self._terminal_reward[code])
        return dict(
            ids=ids, state=state, swing_angle=theta, swing_energy=energy, reward=reward,
            terminated=terminated, truncated=truncated, seated=seated, failure=FAILURE_NAMES[code],
            success_broad=seated, success_strict=strict,
        )

    def swing_metrics(self, sel=slice(None), state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Swing angle θ = arcsin(|r|/L) (rad) and swing energy ½m|ṙ|² + mgL(1 - cos θ) (J) of simulations
        ``sel`` in ``state`` (default: their current true state)."""
        state = self.state[sel] if state is None else state
        r_x, r_y, r_dot_x, r_dot_y = state[:, spaces.SWING_OFFSET.start : spaces.SWING_RATE.stop].T
        theta = np.arcsin(np.minimum(np.hypot(r_x, r_y) / self.cable_length[sel], 1.0))
        energy = (self._half_mass[sel] * (r_dot_x * r_dot_x + r_dot_y * r_dot_y)
                  + self._mgl[sel] * (1.0 - np.cos(theta)))
        return theta, energy

    @property
    def cable_length(self) -> np.ndarray:
        """L_eff per simulation (m), the first entry of ξ."""
        return self.context[:, 0]

    @property
    def payload_mass(self) -> np.ndarray:
        """m per simulation (kg), the second entry of ξ."""
        return self.context[:, 1]

    # ------------------------------------------------------------------ observations
    def observation(self, ids=None) -> dict:
        """What a controller sees: proprioception now, the newest received camera frame, its age, ξ."""
        ids, sel = self._select(ids)
        capture = self.capture[sel]
        return {
            "proprio": self.state[sel, spaces.PROPRIO].copy(),
            "packet": self.frames[ids, capture],
            "observation_age": (self.t[sel] - capture).astype(np.float64)[:, None],
            "capture_step": capture.astype(np.float64)[:, None],
            "context": self.context[sel].copy(),
        }

    # ------------------------------------------------------------------ state extraction
    def _task_state(self, sel) -> tuple[np.ndarray, np.ndarray]:
        """The true 15-D task state of simulations ``sel`` from their joint state, and their cable room (m)."""
        a = self._adr
        qpos, qvel = self._qpos[sel], self._qvel[sel]
        p_pl = qpos[:, a.payload_qpos : a.payload_qpos + 3]
        v_pl = qvel[:, a.payload_qvel : a.payload_qvel + 3]
        p_ee = self.end_effector.position(qpos)
        v_ee = self.end_effector.velocity(qvel)
        s = np.empty((len(qpos), spaces.STATE_DIM))
        s[:, spaces.SWING_OFFSET] = p_pl[:, :2] - p_ee[:, :2]
        s[:, spaces.SWING_RATE] = v_pl[:, :2] - v_ee[:, :2]
        s[:, spaces.HEIGHT_ERROR] = p_pl[:, 2:] - a.half_height
        s[:, spaces.PAYLOAD_VZ] = v_pl[:, 2:]
        s[:, spaces.PAYLOAD_OFFSET] = p_pl[:, :2]
        s[:, spaces.TILT.start], s[:, spaces.YAW.start] = _tilt_yaw(qpos[:, a.payload_qpos + 3 : a.payload_qpos + 7])
        s[:, spaces.EE_OFFSET] = p_ee[:, :2]
        s[:, spaces.EE_VELOCITY] = v_ee
        cable_room = p_ee[:, 2] - p_pl[:, 2] - a.ee_plate_to_payload_top
        return s, cable_room

    # ------------------------------------------------------------------ rendering support
    def mj_data(self, i: int, data: mujoco.MjData | None = None) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """Simulation i as (model, data) with kinematics computed, e.g. for rendering."""
        model = self.models[i]
        data = self.batch.get_data(int(i), data)
        mujoco.mj_forward(model, data)
        return model, data


def validate_actions(actions, n: int) -> np.ndarray:
    """(n, 3) float array of velocity commands; NaN/inf or a wrong shape is a ValueError naming the problem."""
    try:
        a = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"action must be numeric end-effector velocities (m/s): {err}") from None
    if a.shape == (3,) and n == 1:
        a = a[None]
    if a.shape != (n, 3):
        raise ValueError(f"action must have shape {(3,) if n == 1 else (n, 3)} (end-effector velocity vx, vy, vz "
                         f"in m/s), got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"action contains a non-finite value ({a[tuple(bad)]}) at index {tuple(int(b) for b in bad)}")
    return a


class _Addresses:
    """qpos/qvel/sensor addresses, resolved once per model structure (they do not depend on parameters)."""

    def __init__(self, model: mujoco.MjModel):
        free = model.joint("payload_free")
        self.payload_qpos, self.payload_qvel = int(free.qposadr[0]), int(free.dofadr[0])
        contact = [int(model.sensor(f"pin{k}_contact").adr[0]) for k in range(4)]
        rel = [int(model.sensor(f"socket{k}_rel").adr[0]) for k in range(4)]
        if contact != list(range(contact[0], contact[0] + 4)) or rel != list(range(rel[0], rel[0] + 12, 3)):
            raise ValueError("pin sensors must be contiguous (4 contact flags, then 4 relative positions)")
        self.contact = slice(contact[0], contact[0] + 4)
        self.socket_rel = slice(rel[0], rel[0] + 12)
        self.nsensordata = model.nsensordata
        block = model.geom("payload_block")  # its top face is the payload top, at +half_height
        self.half_height = float(block.pos[2] + block.size[2])
        # cable room = end-effector z - payload z - this (plate half-thickness + payload origin to its top)
        self.ee_plate_to_payload_top = float(model.geom("ee_plate").size[2]) + self.half_height
        self.first_hinges = [(int(model.joint(f"cable{c}_j0a").qposadr[0]), int(model.joint(f"cable{c}_j0b").qposadr[0]),
                              int(model.joint(f"cable{c}_j0a").dofadr[0]), int(model.joint(f"cable{c}_j0b").dofadr[0]))
                             for c in range(4)]


def _initial_state(model: mujoco.MjModel, scen: Scenario, adr: _Addresses, end_effector: EndEffector):
    """qpos, qvel, act for the scenario's start: offset end-effector, swung and moving payload, straight cables."""
    data = mujoco.MjData(model)
    start = scen.start
    qpos = model.qpos0.copy()
    act = np.zeros(model.na)
    nominal = model.body("end_effector").pos
    end_effector.place(qpos, act, np.array([start.ee_offset[0], start.ee_offset[1], nominal[2]]))
    # Top hinges rotate every cable by the swing angle towards tilt_direction (rotation Rx(qa)·Ry(qb)).
    alpha, phi = start.swing_tilt, start.tilt_direction
    qb = -np.arcsin(np.sin(alpha) * np.cos(phi))
    qa = np.arctan2(np.sin(alpha) * np.sin(phi), np.cos(alpha))
    for ja, jb, _, _ in adr.first_hinges:
        qpos[ja], qpos[jb] = qa, qb
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    tip = data.site("cable0_tip").xpos.copy()
    anchor_local = model.site("payload_anchor0").pos.copy()
    qpos[adr.payload_qpos : adr.payload_qpos + 3] = tip - anchor_local
    qpos[adr.payload_qpos + 3 : adr.payload_qpos + 7] = [1.0, 0.0, 0.0, 0.0]

    # Initial swing velocity: top-hinge rates whose tip velocity has the requested horizontal part.
    qvel = np.zeros(model.nv)
    v_target = np.asarray(start.swing_velocity, dtype=float)
    if np.any(v_target != 0.0):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacp, None, model.site("cable0_tip").id)
        ja, jb, da, db = adr.first_hinges[0]
        j2 = jacp[:, [da, db]]
        rates = np.linalg.lstsq(j2[:2], v_target, rcond=None)[0]
        for _, _, da_c, db_c in adr.first_hinges:
            qvel[da_c], qvel[db_c] = rates
        qvel[adr.payload_qvel : adr.payload_qvel + 3] = j2 @ rates
    return qpos, qvel, act
