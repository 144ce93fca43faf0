"""The hoisting task over N simulations at once: actuation, physics, task state, outcome, channel.

``HoistCore`` is the one implementation behind both :class:`swingrl.sim.env.HoistEnv` (N = 1) and
:class:`swingrl.sim.vector.HoistVectorEnv`. Physics runs in a ``mujoco.batch.Batch``: each simulation has
its own compiled model (cable length, masses and damping differ per episode) and one ``rollout`` call
advances all of them by a control period on a C++ thread pool, recording the pin-contact sensors in every
substep. Per-episode randomness was drawn by the scenario at reset, so a step never touches a random
generator.

One control step (``EnvConfig.control_dt``, 0.1 s by default) for simulation i:
  1. the velocity command is clipped to the limits and queued (one period of actuation latency);
  2. the command leaving the queue is rate-limited (acceleration limits) and written to the servos;
  3. wind for this step is written to the model; physics advances ``substeps`` substeps;
  4. the true 15-D task state is measured and the task's rules (``swingrl.sim.task``: pin evidence, outcome,
     reward) are applied to it;
  5. the camera channel captures frame t and delivers the newest received frame (its capture step c_t was
     drawn with the episode's channel at reset, eq. 1).

Work on arrays that grow with N (actuation limits, the per-substep pin sensors, the camera frames) is NumPy
over the N simulations. The task state and outcome of one simulation are a few dozen scalar formulas; at the
N of an env (1) or a vector env (8–64) each NumPy call would cost more than its arithmetic, so ``_evaluate``
and the rules it calls run on plain floats, one simulation at a time. Plain floats also use the C library's trigonometry
rather than NumPy's, whose kernels change with the CPU's SIMD level (AVX-512 arcsin differs in the last bit),
so an episode is the same on every machine. ``benchmarks/sim_speed.py`` measures what the env adds to the physics.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import mujoco
import mujoco.batch
import numpy as np

from swingrl import spaces
from swingrl.levels import Level
from swingrl.sim import task
from swingrl.sim.camera_channel import CameraChannel, channel_rng
from swingrl.sim.config import ActuationLimits, EnvConfig, OutcomeConfig, RewardConfig
from swingrl.sim.end_effector import EndEffector, make_end_effector
from swingrl.sim.geometry import GRAVITY
from swingrl.sim.model import build_model
from swingrl.sim.scenario import Scenario, level_number
from swingrl.sim.task import FAILURES

__all__ = ["ActuationLimits", "EnvConfig", "FAILURES", "HoistCore", "JointState", "OutcomeConfig", "RewardConfig",
           "validate_actions", "validate_episode", "validate_seed"]

EPISODE_STOP = 2**63  # episode indices are kept in int64 arrays
SEED_STOP = 2**32  # a benchmark seed keys its episodes' generators with 32 bits (scenario._streams): larger ones alias


class JointState(NamedTuple):
    """One simulation's MuJoCo joint state (copies: changing them changes nothing in the simulation)."""

    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray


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
        self.camera_channels: list[CameraChannel | None] = [None] * self.n  # levels with plate cameras only
        self._camera_data: list[mujoco.MjData | None] = [None] * self.n  # what the cameras' ray casts read
        self._structure: tuple | None = None
        n, T = self.n, self.horizon
        # Per-episode data, drawn by the scenario at reset.
        self.capture_table = np.zeros((n, T + 1), dtype=np.int64)  # c_t of every step (eq. 1)
        self.noise = np.zeros((n, T + 1, spaces.STATE_DIM))  # camera noise of every frame
        self.wind = np.zeros((n, T + 1, 2))  # mean wind + gust of every control period (m/s)
        self.context = np.zeros((n, spaces.CONTEXT_DIM))  # ξ = [L, m, w_x, w_y] at each simulation's current step
        self.entry_limit = np.zeros(n)  # clearance + entry tolerance (m)
        self.min_cable_room = np.zeros(n)  # end-effector closer than this above the payload: slack cables (m)
        self.episode_index = np.zeros(n, dtype=np.int64)  # the scenario key of each simulation's episode …
        self.seed = np.zeros(n, dtype=np.int64)  # … and its benchmark seed
        # Episode progress.
        self.t = np.zeros(n, dtype=np.int64)
        self.done = np.ones(n, dtype=bool)
        self.queue = np.zeros((n, max(config.limits.latency_steps, 0), 3))  # commands not yet executed
        self.command = np.zeros((n, 3))  # the last command received, clipped to the speed limits
        self.v_cmd = np.zeros((n, 3))  # executed (rate-limited) velocity command
        self.frames = np.zeros((n, T + 1, spaces.STATE_DIM))  # captured camera frames (with noise)
        self.capture = np.zeros(n, dtype=np.int64)  # c_t of the newest received frame
        self.premature_contact = np.zeros(n, dtype=bool)
        self.rest_count = np.zeros(n, dtype=np.int64)
        # Results of each simulation's last step (or reset), written by _evaluate.
        self.state = np.zeros((n, spaces.STATE_DIM))  # true task state
        self.cable_room = np.zeros(n)  # end-effector plate bottom above the payload top (m)
        self.swing_angle, self.swing_energy = np.zeros(n), np.zeros(n)
        self.potential = np.zeros(n)  # Φ of the reward shaping (task.potential)
        self.reward = np.zeros(n)
        self.seated, self.strict = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.terminated, self.truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.failure = np.full(n, None, dtype=object)
        self._all_ids = np.arange(n)
        self._max_speed, self._min_speed = config.limits.max_speed, -config.limits.max_speed
        self._max_dv = config.limits.max_change(config.control_dt)
        self._min_dv = -self._max_dv
        # A simulation that MuJoCo stops mid-rollout (its warning counters rose) advanced less than a period.
        self._min_elapsed = config.control_dt - 0.5 * config.physics.timestep

    # ------------------------------------------------------------------ reset
    def reset(self, ids, scenarios: list[Scenario]) -> None:
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        for i, scen in zip(ids, scenarios):
            model = build_model(scen.physical, self.config.physics, self.config.end_effector)
            self._check_structure(model, scen.level)
            self.models[i] = model
            self._model_wind[i] = model.opt.wind
        if self.batch is None:
            self.batch = mujoco.batch.Batch(self.models[ids[0]], nsim=self.n, nthread=self.nthread)
            self._bind()
        self.batch.set_models([m if m is not None else self.models[ids[0]] for m in self.models])
        self.batch.reset(ids, keyframe=0, stage=mujoco.mjtStage.mjSTAGE_NONE)  # "home"; the start state follows
        oc, T = self.config.outcome, self.horizon
        for i, scen in zip(ids.tolist(), scenarios):
            qpos, qvel, act = _initial_state(self.models[i], scen, self._adr, self.end_effector, i)
            self._qpos[i], self._qvel[i], self._act[i] = qpos, qvel, act
            self._ctrl[i] = 0.0
            self.capture_table[i] = scen.channel_draws.capture[: T + 1]
            self.noise[i] = scen.channel_draws.noise[: T + 1]
            self.wind[i] = scen.wind_xy[: T + 1]
            length, mass = scen.physical.cable_length, scen.physical.payload_mass
            self.context[i] = [length, mass, *scen.wind_xy[0]]
            self.entry_limit[i] = scen.physical.clearance + oc.entry_tolerance
            self.min_cable_room[i] = oc.min_cable_height * length
            self.episode_index[i], self.seed[i] = scen.episode, scen.seed
            state, self.cable_room[i] = self._task_state(i)
            self.state[i] = state
            self.swing_angle[i], self.swing_energy[i] = self._swing_metrics(i, state)
            self.potential[i] = task.potential(self.config.reward, math.hypot(*state[spaces.PAYLOAD_OFFSET]),
                                               self.swing_angle[i])
        self.t[ids] = 0
        self.done[ids] = False
        self.queue[ids] = 0.0
        self.command[ids] = 0.0
        self.v_cmd[ids] = 0.0
        self.capture[ids] = 0
        self.premature_contact[ids] = False
        self.rest_count[ids] = 0
        self.reward[ids] = 0.0
        self.seated[ids] = self.strict[ids] = self.terminated[ids] = self.truncated[ids] = False
        self.failure[ids] = None
        self.frames[ids] = 0.0
        self.frames[ids, 0] = self.state[ids] + self.noise[ids, 0]
        for i, scen in zip(ids.tolist(), scenarios):
            self.camera_channels[i] = self._camera_data[i] = None
            if scen.level.cameras:
                self._start_cameras(i, scen)

    def _start_cameras(self, i: int, scen: Scenario) -> None:
        """Simulation i's plate cameras for its episode, and its frame 0 (the reset state's, held from the start:
        what the cameras see of it, or the true state where they see nothing)."""
        dt, level = self.config.control_dt, scen.level
        self.camera_channels[i] = CameraChannel(
            level.cameras, scen.channel.delay, self.horizon, dt, channel_rng(scen.seed, level_number(level), scen.episode),
            blind_step=level.blind_step(dt))
        self._camera_data[i] = mujoco.MjData(self.models[i])
        packet = self._camera_frame(i, 0)
        if packet is not None:
            self.frames[i, 0] = packet

    def _camera_frame(self, i: int, t: int) -> np.ndarray | None:
        model, data = self.models[i], self._camera_data[i]
        self.batch.get_data(i, data)
        mujoco.mj_kinematics(model, data)
        return self.camera_channels[i].frame(t, model, data, self.state[i])

    def _check_structure(self, model: mujoco.MjModel, level: Level) -> None:
        structure = (model.nq, model.nv, model.na, model.nsensordata, model.ngeom, model.nbody)
        if self._structure is None:
            self._structure = structure
            self._adr = _Addresses(model)
            self.end_effector: EndEffector = make_end_effector(model, self.config)
        elif structure != self._structure:
            raise ValueError(
                f"level {level.name} has a different model structure from the other simulations in this batch "
                f"(cable links differ); use one HoistCore per cable-link count")

    def _bind(self) -> None:
        b = self.batch
        self._qpos, self._qvel, self._act, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("act"), b.bind("ctrl")
        self._time = b.bind("time")
        self.end_effector.bind(b)

    # ------------------------------------------------------------------ step
    def _select(self, ids) -> tuple[np.ndarray, slice | np.ndarray]:
        """(ids, selector): a plain slice when all simulations step together, which NumPy indexes without copies."""
        if ids is None:
            return self._all_ids, slice(None)
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        full = len(ids) == self.n and np.array_equal(ids, self._all_ids)
        return ids, (slice(None) if full else ids)

    def step(self, actions: np.ndarray, ids=None) -> None:
        """Advance the simulations ``ids`` (default: all) by one control step.

        Results are in the per-simulation arrays (``state``, ``reward``, ``terminated``, ``failure``, …); the envs
        read them through :meth:`info`, :meth:`outcome_info` and :meth:`observation`.
        """
        ids, sel = self._select(ids)
        everyone = isinstance(sel, slice)
        actions = validate_actions(actions, len(ids))
        if np.count_nonzero(self.done[sel]):
            raise RuntimeError("step() called on a finished episode; call reset() first")
        commanded = np.minimum(np.maximum(actions, self._min_speed), self._max_speed)
        self.command[sel] = commanded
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
        self.end_effector.command(ctrl, v, ids)
        if not everyone:
            self._ctrl[sel] = ctrl
        t = self.t[sel]
        for i, w in zip(ids, self.wind[ids, t]):  # the wind of this control period
            self._model_wind[i][:2] = w

        time_before = self._time[sel].copy()
        raised = False
        try:
            sensordata = self.batch.rollout(self.substeps, record=("sensordata",),
                                            ids=None if everyone else ids)["sensordata"]
        except mujoco.batch.SimulationError as err:  # MuJoCo raised in some simulations: those are unstable
            sensordata = np.zeros((len(ids), self.substeps, self._adr.nsensordata))
            raised = np.isin(ids, np.asarray(err.ids))
        stopped = (self._time[sel] - time_before < self._min_elapsed) | raised
        t = t + 1
        self.t[sel] = t
        self.context[sel, 2:] = self.wind[ids, t]
        for k, (i, t_i, unstable) in enumerate(zip(ids.tolist(), t.tolist(), stopped.tolist())):
            self._evaluate(i, t_i, sensordata[k], unstable)

        # Camera channel: capture frame t, deliver the newest received one.
        self.frames[ids, t] = self.state[sel] + self.noise[ids, t]
        self.capture[sel] = self.capture_table[ids, t]
        for i, t_i in zip(ids.tolist(), t.tolist()):  # plate cameras: what they see, and what it leaves received
            if self.camera_channels[i] is not None:
                packet = self._camera_frame(i, t_i)
                self.frames[i, t_i] = 0.0 if packet is None else packet
                self.capture[i] = self.camera_channels[i].capture

    def _evaluate(self, i: int, t: int, sensordata: np.ndarray, unstable: bool) -> None:
        """Simulation i after its rollout to step t: measure, then apply the task's rules (``swingrl.sim.task``).

        ``sensordata`` is its (substeps, nsensordata) record; ``unstable`` says MuJoCo stopped or failed it.
        """
        oc, a = self.config.outcome, self._adr
        unstable = unstable or not np.abs(self._qvel[i]).max() <= oc.max_speed  # a NaN speed fails too
        if unstable:  # keep the last good state, so no NaN reaches metrics; finite speeds keep qpos finite
            state, cable_room = self.state[i].tolist(), float(self.cable_room[i])
        else:
            state, cable_room = self._task_state(i)
            self.state[i], self.cable_room[i] = state, cable_room
        tilt = state[spaces.TILT.start]

        if unstable:
            evidence = task.PinEvidence(False, 0, False)
        else:  # sensor layout: 4 contact flags, then 4 relative positions, in every substep
            low = state[spaces.HEIGHT_ERROR.start] <= oc.seat_height_tolerance
            evidence = task.pins(oc, sensordata[:, a.contact], sensordata[:, a.socket_rel], self.entry_limit[i],
                                 low, tilt, int(self.rest_count[i]))
            if evidence.touched_unentered:
                self.premature_contact[i] = True
        self.rest_count[i] = evidence.rest_steps

        theta, energy = self._swing_metrics(i, state)
        payload_distance = math.hypot(*state[spaces.PAYLOAD_OFFSET])
        failure = task.failure_of(oc, unstable=unstable, seated=evidence.seated, tilt=tilt,
                                  payload_distance=payload_distance, ee_distance=math.hypot(*state[spaces.EE_OFFSET]),
                                  cable_room=cable_room, min_cable_room=self.min_cable_room[i],
                                  rest_steps=evidence.rest_steps, step=t, horizon=self.horizon)
        result = task.outcome(evidence.seated, bool(self.premature_contact[i]), failure)
        potential = task.potential(self.config.reward, payload_distance, theta)
        self.reward[i] = task.reward(self.config.reward, float(self.potential[i]), potential, result)
        self.swing_angle[i], self.swing_energy[i], self.potential[i] = theta, energy, potential
        self.seated[i], self.strict[i], self.failure[i] = result.seated, result.strict, result.failure
        self.terminated[i], self.truncated[i] = result.terminated, result.truncated
        self.done[i] = result.terminated or result.truncated

    def _swing_metrics(self, i: int, state: list[float]) -> tuple[float, float]:
        return task.swing_metrics(state[spaces.SWING_OFFSET], state[spaces.SWING_RATE], float(self.context[i, 0]),
                                  float(self.context[i, 1]), GRAVITY)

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

    def info(self, ids=None) -> dict[str, np.ndarray]:
        """The ``info`` of both envs, one entry per simulation (the single env unpacks element 0).

        Privileged quantities (the true ``state``, swing angle and energy) are for metrics and critics, never
        for a controller; ``command`` is the last received command clipped to the speed limits."""
        ids, sel = self._select(ids)
        return {
            "episode_index": self.episode_index[sel].copy(), "seed": self.seed[sel].copy(),
            "step": self.t[sel].copy(), "state": self.state[sel].copy(),
            "swing_angle": self.swing_angle[sel].copy(), "swing_energy": self.swing_energy[sel].copy(),
            "observation_age": self.t[sel] - self.capture[sel],
            "premature_contact": self.premature_contact[sel].copy(), "command": self.command[sel].copy(),
        }

    def outcome_info(self, ids=None) -> dict[str, np.ndarray]:
        """How each simulation's episode ended (meaningful once it has): broad/strict success and the failure."""
        ids, sel = self._select(ids)
        return {"success_broad": self.seated[sel].copy(), "success_strict": self.strict[sel].copy(),
                "failure": self.failure[sel].copy()}

    # ------------------------------------------------------------------ read-only view (benchmarks, tests)
    def joint_state(self, i: int) -> JointState:
        """Simulation i's qpos, qvel and act (copies)."""
        return JointState(self._qpos[i].copy(), self._qvel[i].copy(), self._act[i].copy())

    def set_joint_state(self, i: int, qpos=None, qvel=None, act=None) -> None:
        """Overwrite simulation i's joint state (tests and studies only, e.g. a corrupted state)."""
        for target, value in ((self._qpos, qpos), (self._qvel, qvel), (self._act, act)):
            if value is not None:
                target[i] = value

    # ------------------------------------------------------------------ state extraction
    def _task_state(self, i: int) -> tuple[list[float], float]:
        """The true 15-D task state of simulation i from its joint state, and its cable room (m)."""
        a = self._adr
        qpos, qvel = self._qpos[i].tolist(), self._qvel[i].tolist()
        x_pl, y_pl, z_pl, qw, qx, qy, qz = qpos[a.payload_qpos : a.payload_qpos + 7]
        vx_pl, vy_pl, vz_pl = qvel[a.payload_qvel : a.payload_qvel + 3]
        (x_ee, y_ee, z_ee), v_ee = self.end_effector.kinematics(qpos, qvel)
        s = [0.0] * spaces.STATE_DIM
        s[spaces.SWING_OFFSET] = x_pl - x_ee, y_pl - y_ee
        s[spaces.SWING_RATE] = vx_pl - v_ee[0], vy_pl - v_ee[1]
        s[spaces.HEIGHT_ERROR.start] = z_pl - a.half_height
        s[spaces.PAYLOAD_VZ.start] = vz_pl
        s[spaces.PAYLOAD_OFFSET] = x_pl, y_pl
        # Tilt: angle between body z and world z, R[2, 2] = 1 - 2(x² + y²); yaw = atan2(R[1, 0], R[0, 0]).
        s[spaces.TILT.start] = math.acos(max(1.0 - 2.0 * (qx * qx + qy * qy), -1.0))
        s[spaces.YAW.start] = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        s[spaces.EE_OFFSET] = x_ee, y_ee
        s[spaces.EE_VELOCITY] = v_ee
        return s, z_ee - z_pl - a.ee_plate_to_payload_top

    # ------------------------------------------------------------------ rendering support
    def mj_data(self, i: int, data: mujoco.MjData | None = None) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """Simulation i as (model, data) with kinematics computed, e.g. for rendering."""
        model = self.models[i]
        data = self.batch.get_data(int(i), data)
        mujoco.mj_forward(model, data)
        return model, data


def validate_actions(actions, n: int) -> np.ndarray:
    """(n, 3) float array of velocity commands; NaN/inf, a wrong shape or a non-real type (bool, complex, str)
    is a ValueError naming the problem."""
    try:
        a = np.asarray(actions)
    except (TypeError, ValueError) as err:
        raise ValueError(f"action must be numeric end-effector velocities (m/s): {err}") from None
    if a.dtype.kind not in "fiu":  # NumPy would read True as 1 m/s and drop an imaginary part with a warning
        raise ValueError(f"action must be real numeric end-effector velocities (m/s), got dtype {a.dtype}")
    a = a.astype(np.float64, copy=False)
    if a.shape == (3,) and n == 1:
        a = a[None]
    if a.shape != (n, 3):
        raise ValueError(f"action must have shape {(3,) if n == 1 else (n, 3)} (end-effector velocity vx, vy, vz "
                         f"in m/s), got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"action contains a non-finite value ({a[tuple(bad)]}) at index {tuple(int(b) for b in bad)}")
    return a


def validate_episode(episode, name: str = "episode") -> int:
    """An episode index as an int in 0 … 2⁶³ − 1; a float, bool, string or out-of-range index is a ValueError.
    Both envs check their episode keys here, so they accept and refuse the same ones."""
    return _whole(episode, name, "episode index", EPISODE_STOP)


def validate_seed(seed, name: str = "seed") -> int:
    """A benchmark seed as an int in 0 … 2³² − 1 (see ``SEED_STOP``); anything else is a ValueError."""
    return _whole(seed, name, "benchmark seed", SEED_STOP)


def _whole(value, name: str, what: str, stop: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < stop:
        raise ValueError(f"{name} must be a whole {what} >= 0 and < 2**{stop.bit_length() - 1}, got {value!r}")
    return int(value)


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


def _initial_state(model: mujoco.MjModel, scen: Scenario, adr: _Addresses, end_effector: EndEffector, i: int):
    """qpos, qvel, act for the scenario's start: offset end-effector, swung and moving payload, straight cables."""
    data = mujoco.MjData(model)
    start = scen.start
    qpos = model.qpos0.copy()
    act = np.zeros(model.na)
    nominal = end_effector.home(model)
    end_effector.place(i, qpos, act, np.array([start.ee_offset[0], start.ee_offset[1], nominal[2]]))
    # Top hinges rotate every cable by the swing angle towards tilt_direction (rotation Rx(qa)·Ry(qb)).
    # Scalar math and a hand-solved 2x2 system below, not NumPy/LAPACK, whose kernels vary with the CPU.
    alpha, phi = float(start.swing_tilt), float(start.tilt_direction)
    qb = -math.asin(math.sin(alpha) * math.cos(phi))
    qa = math.atan2(math.sin(alpha) * math.sin(phi), math.cos(alpha))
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
    vx, vy = (float(v) for v in start.swing_velocity)
    if vx != 0.0 or vy != 0.0:
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacp, None, model.site("cable0_tip").id)
        _, _, da, db = adr.first_hinges[0]
        (a, b), (c, d) = jacp[0, [da, db]].tolist(), jacp[1, [da, db]].tolist()  # tip xy velocity per hinge rate
        det = a * d - b * c
        rate_a, rate_b = (d * vx - b * vy) / det, (a * vy - c * vx) / det
        for _, _, da_c, db_c in adr.first_hinges:
            qvel[da_c], qvel[db_c] = rate_a, rate_b
        qvel[adr.payload_qvel : adr.payload_qvel + 3] = jacp[:, da] * rate_a + jacp[:, db] * rate_b
    return qpos, qvel, act
