"""The controller on a rig: driven by a clock and by messages instead of env steps (docs, "Running on your rig").

:class:`RigController` ticks every ``RuntimeConfig.control_dt`` of rig time (the caller sleeps on a
:class:`~swingrl.rig.config.RigClock`) and is fed messages (:mod:`swingrl.rig.messages`) that arrive at any time:
late, duplicated, out of order, from the future, or not at all. Each tick builds the observation a
:class:`~swingrl.sim.env.HoistEnv` would give (:class:`swingrl.spaces.Observation`) from the messages, steps the
Agent (estimate ŝ, prior u_base and a_base, residual, gate), passes the command through the safety supervisor
(:mod:`swingrl.rig.supervisor`) and returns it as a time-stamped :class:`~swingrl.rig.messages.Command`.

Threads: :meth:`RigController.on_message` only appends (message, arrival) to an inbox under a lock, so it is cheap
and safe from a middleware callback thread; :meth:`RigController.tick` takes the whole inbox at its start and
handles it on the control thread: e-stops first, then proprioception, contexts and camera packets, each kind in
arrival order (so a packet is checked against the proprioception and context that came with it). Every rule and
the agent run on that one thread, and a replay that feeds each tick its logged inbox (:mod:`swingrl.rig.replay`)
computes the same commands. The inbox is bounded per kind (``INBOX_LIMITS``, the oldest dropped and counted, an
e-stop engagement never lost), so a flood cannot stall a tick: a tick's work is bounded and does not depend on the
wall clock.

States: with no trial (before the first :meth:`~RigController.start`, after :meth:`~RigController.end`) every
tick is a zero command of mode "idle" (or "estop"), tick -1; an idle tick applies e-stops and discards every other
input (counted), so nothing stale survives into the next trial. :meth:`~RigController.announce` (the server
received a trial start) discards what is queued and keeps what arrives after it for the trial. Every command is
valid for ``RuntimeConfig.command_lifetime`` after its stamp.

Time. The step index of rig time t is k(t) = round((t − start) / control_dt), ``start`` being the time of tick 0
(:meth:`RigController.start`). A camera packet's capture step is c = k(capture_stamp) and its age at a tick is
τ = k(now) − c control steps, the observation age of eq. (1) (a packet captured 0.14 s before a tick is 1 step
old, one captured 0.16 s before it 2). The step a tick runs is k(now), so a late tick uses the time that really
passed: the steps it skipped are stepped first, each with the command that kept executing during it (the one sent
last) as the executed command, so the world model's rollout and the prior's integrators stay on the time grid. A
second tick within the step of the previous one does not step the agent again (its proposal is supervised anew).
A command's ``tick`` is the step index k(now).

Observation. ``proprio`` is the end-effector offset and velocity at the tick's time, ``context`` the newest
:class:`~swingrl.rig.messages.Context`. The packet's camera entries come from the newest accepted camera packet;
its end-effector entries (a simulated frame holds the end-effector state at its capture step) are the
proprioception at the capture instant, linearly interpolated between the two proprio messages around it (a
message stamped at the instant is used as it is; before or after the history, the nearest message), filled once,
when the packet is first used. A simulated rig that sends proprioception stamped at every step therefore gives the
env's packets bit for bit, and ``tests/test_rig_runtime.py`` checks that the commands then equal the in-process
agent's at every step.

Start. Tick 0 is at ``start``; the command is zero (mode "wait") until a camera packet captured since the start,
proprioception and a context have all arrived. The agent is then reset on the observation at the newest packet's
capture step and stepped from there to the current step with the zero commands sent meanwhile, so its first
estimate already accounts for the packet's age.

Clock jumps: a tick whose time is earlier than the previous tick's, or later than it by more than
``SupervisorConfig.max_clock_jump``, latches mode "fault" (zero command) until the next :meth:`start`. After a
jump, every age, step index and the estimator's rollout derive from a clock that cannot be trusted, and the last
command executed for an unknown time: stopping and waiting for the operator to restart the trial is the only
safe choice, and a restart is cheap.
"""

from __future__ import annotations

import bisect
import collections
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np

from swingrl import spaces
from swingrl.agents.base import Agent
from swingrl.rig.config import RuntimeConfig, SupervisorConfig
from swingrl.rig.log import TickLog
from swingrl.rig.messages import KIND, CameraAlive, CameraPacket, Command, Context, EStop, Proprio
from swingrl.rig.supervisor import (STAMP_TOLERANCE, Supervisor, camera_alive_refusal, camera_refusal,
                                    context_refusal, new_counters, proprio_refusal)

INPUTS = (Proprio, CameraPacket, CameraAlive, Context, EStop)  # what on_message takes
# messages of a kind the inbox holds between two ticks (a rig sends one of each per period): a flood drops the oldest
INBOX_LIMITS = {Proprio: 64, CameraPacket: 64, CameraAlive: 16, Context: 16, EStop: 64}
HANDLING_ORDER = (EStop, Proprio, Context, CameraAlive, CameraPacket)  # a tick's inputs by kind: a packet is checked against
# the proprioception and context of the same tick
MAX_PACKETS = 64  # accepted camera packets kept while the agent has not started (it keeps only what it needs)


@dataclass
class _Packet:
    message: CameraPacket
    step: int  # capture step k(capture_stamp)
    vector: np.ndarray | None = None  # the 15-D packet, its end-effector entries filled at first use


class RigController:
    """The trained controller as a rig runs it: ``start``, then ``on_message`` whenever a message arrives and
    ``tick`` every control period, in every state: with no trial (before the first ``start``, after ``end``) a
    tick is a zero command of mode "idle" (or "estop"), so the rig always sees a live controller. ``make_agent``
    is called once, here, so a trial start costs nothing (tick 0 is not delayed by loading networks); the agent is
    reset at the start of every trial.

    ``clock_scale``: the rig clock's acceleration (``RigClock.scale``), to tell a tick's computation time in rig
    seconds from the wall-clock seconds it is measured in."""

    def __init__(self, make_agent: Callable[[], Agent], supervisor: SupervisorConfig = SupervisorConfig(),
                 runtime: RuntimeConfig = RuntimeConfig(), log: TickLog | None = None, *, clock_scale: float = 1.0):
        if not (math.isfinite(clock_scale) and clock_scale > 0):
            raise ValueError(f"clock_scale must be positive, got {clock_scale}")
        self.agent = make_agent()
        self.supervisor_config, self.runtime_config = supervisor, runtime
        self.dt = runtime.control_dt
        self.clock_scale = clock_scale
        self.log = log
        self.counters = new_counters()
        self.supervisor = Supervisor(supervisor, self.dt, self.counters, horizon=runtime.command_lifetime)
        self._lock = threading.Lock()
        self._inbox = {kind: collections.deque() for kind in INBOX_LIMITS}  # kind -> (sequence, message, arrival)
        self._sequence = 0
        self._overflow = 0  # inputs dropped by a full inbox since the last tick
        self._engaged: EStop | None = None  # an engagement since the last tick: it survives any overflow
        self._proprio_stamps: list[float] = []  # the proprioception history, in stamp order
        self._proprio: list[Proprio] = []
        self._sent: collections.deque = collections.deque(maxlen=64)  # (stamp, velocity, valid_until) sent
        self._context: Context | None = None
        self._history = supervisor.stop_after + supervisor.max_clock_jump + self.dt  # s of proprio kept
        self.trial = 0
        self._start: float | None = None  # None: no trial (idle)
        self._announced = False  # a start is due: idle ticks keep the inputs for it
        self._agent_step: int | None = None
        self._last_command: Command | None = None
        self._last_record: dict | None = None
        if log is not None:
            log.write_config(supervisor, runtime, clock_scale)

    # ------------------------------------------------------------------ the API the middleware calls
    def start(self, now: float) -> None:
        """A trial starts: tick 0 is at rig time ``now``. Counters, camera packets and the agent start afresh;
        proprioception and context are kept (measurements of the same clock); a latched e-stop stays latched.
        What arrived while idle was discarded by the idle ticks, except since :meth:`announce`."""
        if not math.isfinite(now):
            raise ValueError(f"start time must be a finite rig time, got {now}")
        self._announced = False
        self.trial += 1
        self._start, self._last_time = float(now), float(now)
        self._step = -1  # the last step a tick ran
        self._agent_step: int | None = None  # the last step the agent was stepped at (None: not started)
        self._origin = 0  # the step the agent was reset at
        self._packets: list[_Packet] = []  # accepted, in capture order; the first is the one the agent used last
        self._proposal: np.ndarray | None = None  # the agent's command at its last step
        self._camera_alive: float | None = None  # the newest heartbeat's stamp this trial (None: the rig sends none)
        self.counters.update(new_counters())
        self.supervisor.start()

    def announce(self, now: float, since: float = math.inf) -> None:
        """A trial start is due (the server received it at rig time ``since``; default: everything queued is
        older): what is queued and arrived before ``since`` is discarded (e-stops aside), and the idle ticks until
        the start keep the rest and what arrives
        later for the trial (a rig sends tick 0's inputs before tick 0)."""
        with self._lock:
            for kind, queue in self._inbox.items():
                kept = [item for item in queue if item[2] >= since or kind is EStop]
                self.counters["dropped_idle"] += len(queue) - len(kept)
                queue.clear()
                queue.extend(kept)
        self._announced = True

    def count_dropped(self, inputs: int) -> None:
        """Inputs the middleware dropped before they reached the inbox (its own bounded queue overflowed)."""
        self.counters["dropped_overflow"] += inputs

    def end(self) -> None:
        """The trial ends: idle (zero commands, mode "idle") until the next start."""
        self._start, self._agent_step, self._announced = None, None, False
        self.supervisor.end()

    @property
    def idle(self) -> bool:
        return self._start is None

    def on_message(self, message, arrival: float) -> None:
        """Queue a message received at rig time ``arrival``; the next tick handles it (any thread may call this).
        Each kind's queue is bounded (``INBOX_LIMITS``): when full, its oldest message is dropped and counted; an
        e-stop engagement is never lost."""
        if not isinstance(message, INPUTS):
            raise ValueError(f"the controller takes {', '.join(KIND[c] for c in INPUTS)} messages, "
                             f"not {type(message).__name__}")
        with self._lock:
            queue = self._inbox[type(message)]
            if len(queue) >= INBOX_LIMITS[type(message)]:
                queue.popleft()
                self._overflow += 1
            self._sequence += 1
            queue.append((self._sequence, message, float(arrival)))
            if isinstance(message, EStop) and message.engaged and self._engaged is None:
                self._engaged = message

    def _take_inbox(self) -> tuple[list[tuple[object, float]], EStop | None, int]:
        """Everything queued, in arrival order, with the first engagement among it (or dropped from it) and the
        overflow count; the inbox is empty after."""
        with self._lock:
            queued = sorted(item for queue in self._inbox.values() for item in queue)
            for queue in self._inbox.values():
                queue.clear()
            engaged, self._engaged = self._engaged, None
            overflow, self._overflow = self._overflow, 0
        return [(message, arrival) for _, message, arrival in queued], engaged, overflow

    def _take_estops(self) -> tuple[list[tuple[object, float]], EStop | None, int]:
        """The queued e-stops only (the rest stays queued for the announced trial)."""
        with self._lock:
            queue = self._inbox[EStop]
            queued = [(message, arrival) for _, message, arrival in queue]
            queue.clear()
            engaged, self._engaged = self._engaged, None
        return queued, engaged, 0

    def tick(self, now: float) -> Command:
        """One control tick at rig time ``now``: the command to send."""
        began = time.perf_counter()
        if not math.isfinite(now):
            raise ValueError(f"tick time must be a finite rig time, got {now}")
        if self.idle and self._announced:
            inbox, engaged, overflow = self._take_estops()
        else:
            inbox, engaged, overflow = self._take_inbox()
        c, sup = self.counters, self.supervisor
        c["dropped_overflow"] += overflow
        if self.idle:
            return self._idle_tick(now, inbox, engaged, began)
        c["ticks"] += 1
        inputs = self._handle_inputs(inbox, engaged, now)
        previous, self._last_time = self._last_time, now
        if now < previous - STAMP_TOLERANCE or now - previous > self.supervisor_config.max_clock_jump:
            c["clock_jumps"] += 1
            sup.latch_fault(f"rig time went from {previous:.6f} s to {now:.6f} s at one tick")
        step = self.step_of(now)
        skipped, early, proposal = 0, False, None
        if sup.fault is None:
            early = step <= self._step
            if early:
                c["early_ticks"] += 1
            else:
                skipped, self._step = step - self._step - 1, step
                c["skipped_steps"] += skipped
            ready = self._agent_step is not None or (not early and self._startable(step))
            alive = None if self._camera_alive is None else now - self._camera_alive
            mode = sup.mode_of(ready, self._camera_age(now), self._proprio_age(now), alive)
            if ready and not early:
                proposal = self._step_agent(step, now, mode)
            else:
                proposal = self._proposal if ready else None
                sup.command(proposal, mode, step, self._dead_reckoned(now))
        else:
            sup.command(None, "fault", step, None)
        computed = time.perf_counter() - began
        if skipped or computed * self.clock_scale > self.dt:
            c["overruns"] += 1
        command = self._send(now, step, sup.previous, sup.mode)
        self._last_record = self._record(command, inputs, proposal, skipped, early, computed)
        if self.log is not None:
            self.log.write_tick(self._last_record)
        return command

    def _send(self, now: float, step: int, velocity: np.ndarray, mode: str) -> Command:
        command = Command(now, step, tuple(float(v) for v in velocity), mode,
                          now + self.runtime_config.command_lifetime)
        self._last_command = command
        self._sent.append((command.stamp, np.array(command.velocity), command.valid_until))
        return command

    def supersede(self, command: Command) -> None:
        """The middleware sent ``command`` instead of the last one (it had expired before it could leave): what
        the rig executes from now on, for the supervisor's next acceleration limit and dead reckoning."""
        self.supervisor.previous = np.array(command.velocity, dtype=float)
        self._last_command = command
        self._sent.append((command.stamp, np.array(command.velocity), command.valid_until))

    def _idle_tick(self, now: float, inbox: list, engaged: EStop | None, began: float) -> Command:
        """No trial: e-stops act (engage, release), every other input is discarded and counted; a zero command."""
        inputs = []
        if engaged is not None:
            self.supervisor.engage(engaged.stamp, now)
        for message, arrival in inbox:
            outcome = self._estop(message, now) if isinstance(message, EStop) else "dropped_idle"
            if outcome in self.counters:
                self.counters[outcome] += 1
            inputs.append(_input_record(message, arrival, outcome))
        self.supervisor.mode = "estop" if self.supervisor.estop else "idle"
        self.supervisor.previous = np.zeros(3)
        command = self._send(now, -1, self.supervisor.previous, self.supervisor.mode)
        self._last_record = {
            "trial": self.trial, "start": None, "tick": -1, "time": now, "mode": command.mode, "inputs": inputs,
            "skipped_steps": 0, "early": False, "camera_age": None, "proprio_age": None, "observation_age": None,
            "capture_stamp": None, "state_estimate": None, "target": None, "base_action": None, "residual": None,
            "proposal": None, "command": list(command.velocity), "counters": dict(self.counters),
            "compute_time": time.perf_counter() - began, "lateness": 0.0}
        if self.log is not None:
            self.log.write_tick(self._last_record)
        return command

    def status(self) -> dict:
        """The controller's state for an operator (JSON-serialisable)."""
        record = self._last_record or {}
        return {"mode": self.supervisor.mode, "trial": self.trial, "start": self._start, "idle": self.idle,
                "tick": record.get("tick"), "time": record.get("time"),
                "started": not self.idle and self._agent_step is not None,
                "camera_age": record.get("camera_age"), "observation_age": record.get("observation_age"),
                "proprio_age": record.get("proprio_age"), "estop": self.supervisor.estop,
                "fault": self.supervisor.fault, "counters": dict(self.counters),
                "command": None if self._last_command is None else asdict(self._last_command)}

    def step_of(self, t: float) -> int:
        """The control step index of rig time ``t`` in this trial: round((t − start) / control_dt)."""
        if self.idle:
            raise RuntimeError("no trial: call start(now) first")
        return round((t - self._start) / self.dt)

    # ------------------------------------------------------------------ inputs
    def _handle_inputs(self, inbox: list, engaged: EStop | None, now: float) -> list[dict]:
        """Apply the input rules to a tick's inputs, kind by kind (``HANDLING_ORDER``, e-stops first), in arrival
        order within a kind; their fates for the log, in arrival order. The bounded inbox bounds a tick's work (at
        most the sum of ``INBOX_LIMITS`` inputs), and the work does not depend on the wall clock, so a replay of
        the log makes the same decisions."""
        if engaged is not None:
            self.supervisor.engage(engaged.stamp, now)
        fates: dict[int, dict] = {}
        for kind in HANDLING_ORDER:
            for index, (message, arrival) in enumerate(inbox):
                if isinstance(message, kind):
                    fates[index] = _input_record(message, arrival, self._accept(message, now))
        return [fates[index] for index in range(len(inbox))]

    def _accept(self, message, now: float) -> str:
        """Apply the input rules to one message: "used" (or the e-stop's action) or the counter that refused it."""
        if isinstance(message, EStop):
            outcome = self._estop(message, now)
        elif isinstance(message, CameraPacket):
            newest = self._packets[-1].message if self._packets else None
            ee = self._proprio_position_at(message.capture_stamp) if self._proprio else None
            length = self._context.cable_length if self._context is not None else None
            outcome = camera_refusal(self.supervisor_config, message, now, self._start, newest, ee, length) or "used"
            if outcome == "used":
                self._packets.append(_Packet(message, self.step_of(message.capture_stamp)))
                if self._agent_step is None and len(self._packets) > MAX_PACKETS:
                    del self._packets[:-MAX_PACKETS]
                self.counters["packets_used"] += 1
        elif isinstance(message, CameraAlive):
            outcome = camera_alive_refusal(message, now) or "used"
            if outcome == "used":
                self._camera_alive = max(message.stamp, self._camera_alive or -math.inf)
        elif isinstance(message, Proprio):
            newest = self._proprio[-1] if self._proprio else None
            outcome = proprio_refusal(self.supervisor_config, message, now, newest) or self._add_proprio(message)
        else:
            outcome = context_refusal(message, now, self._context) or "used"
            if outcome == "used":
                self._context = message
        if outcome in self.counters:
            self.counters[outcome] += 1
        return outcome

    def _estop(self, message: EStop, now: float) -> str:
        """An engagement always counts, whatever its stamp; a release needs a finite stamp, not from the future,
        after the engagement's."""
        if message.engaged:
            self.supervisor.engage(message.stamp, now)
            return "engaged"
        if not math.isfinite(message.stamp):
            return "rejected_nonfinite"
        if message.stamp > now + STAMP_TOLERANCE:
            return "dropped_future"
        return "released" if self.supervisor.release(message.stamp) else "stale_releases"

    def _add_proprio(self, message: Proprio) -> str:
        stamps = self._proprio_stamps
        if stamps and message.stamp < stamps[-1] - self._history:
            return "dropped_old"
        i = bisect.bisect_left(stamps, message.stamp)
        if i < len(stamps) and stamps[i] == message.stamp:
            return "duplicates"
        stamps.insert(i, message.stamp)
        self._proprio.insert(i, message)
        old = bisect.bisect_left(stamps, stamps[-1] - self._history) - 1  # keep one sample before the window
        if old > 0:
            del stamps[:old], self._proprio[:old]
        return "used"

    def _dead_reckoned(self, now: float) -> np.ndarray | None:
        """The end-effector position at ``now``: the newest proprioception moved on by the commands sent since it
        was measured (each from its stamp to the next command or its expiry), so the workspace box is checked
        where the end effector has gone, not where it last was seen (None before any proprioception)."""
        if not self._proprio:
            return None
        newest = self._proprio[-1]
        position, t = np.array(newest.ee_position, dtype=float), newest.stamp
        sent = list(self._sent)
        first = len(sent) - 1  # the command executing when the proprio was measured, and those after it
        while first > 0 and sent[first][0] > t:
            first -= 1
        for k, (stamp, velocity, valid_until) in enumerate(sent[first:], start=first):
            following = sent[k + 1][0] if k + 1 < len(sent) else now
            begin, end = max(stamp, t), min(following, valid_until, now)
            if end > begin:
                position += velocity * (end - begin)
        return position

    # ------------------------------------------------------------------ the observation
    def _proprio_position_at(self, t: float) -> np.ndarray:
        """The end-effector position (target frame) at rig time t, interpolated as :meth:`_proprio_at` is."""
        stamps, history = self._proprio_stamps, self._proprio
        i = min(max(bisect.bisect_left(stamps, t), 1), len(stamps) - 1)
        if len(stamps) == 1 or t <= stamps[0] or t >= stamps[-1]:
            return np.array(history[0 if t <= stamps[0] else -1].ee_position, dtype=float)
        a, b = np.array(history[i - 1].ee_position), np.array(history[i].ee_position)
        return a + (t - stamps[i - 1]) / (stamps[i] - stamps[i - 1]) * (b - a)

    def _proprio_at(self, t: float) -> np.ndarray:
        """obs["proprio"] at rig time t: the message stamped at t, else linearly interpolated between the two around
        it, else (outside the history) the nearest."""
        stamps, history = self._proprio_stamps, self._proprio
        i = bisect.bisect_left(stamps, t - STAMP_TOLERANCE)
        if i < len(stamps) and stamps[i] <= t + STAMP_TOLERANCE:
            return _proprio_vector(history[i])
        if i == 0 or i == len(stamps):
            return _proprio_vector(history[min(i, len(stamps) - 1)])
        a, b = _proprio_vector(history[i - 1]), _proprio_vector(history[i])
        return a + (t - stamps[i - 1]) / (stamps[i] - stamps[i - 1]) * (b - a)

    def _packet_index(self, step: int) -> int:
        """The index of the newest accepted packet captured at or before ``step`` (-1: none)."""
        return max((k for k, p in enumerate(self._packets) if p.step <= step), default=-1)

    def _packet_for(self, step: int) -> _Packet | None:
        k = self._packet_index(step)
        return self._packets[k] if k >= 0 else None

    def _startable(self, step: int) -> bool:
        return self._packet_for(step) is not None and bool(self._proprio) and self._context is not None

    def _observation(self, step: int, t: float) -> spaces.Observation:
        """The HoistEnv observation of ``step`` (rig time ``t``), with steps counted from the agent's reset."""
        packet = self._packet_for(step)
        if packet.vector is None:
            vector = np.zeros(spaces.STATE_DIM)
            vector[spaces.CAMERA] = packet.message.camera_entries()
            vector[spaces.PROPRIO] = self._proprio_at(packet.message.capture_stamp)
            packet.vector = vector
        capture = min(packet.step, step)
        return {"proprio": self._proprio_at(t), "packet": packet.vector.copy(),
                "observation_age": np.array([float(step - capture)]),
                "capture_step": np.array([float(capture - self._origin)]),
                "context": np.array(self._context.entries(), dtype=float)}

    # ------------------------------------------------------------------ the agent
    def _step_agent(self, step: int, now: float, mode: str) -> np.ndarray:
        """Step the agent up to ``step`` (resetting it first if it has not started); its proposal at ``step``."""
        if self._agent_step is None:
            self._origin = min(self._packet_for(step).step, step)
            self.agent.reset(self._observation(self._origin, self._time_of(self._origin)))
            self._agent_step = self._origin - 1
        for missed in range(self._agent_step + 1, step):  # no tick ran: the last command sent kept executing
            self._act(self._observation(missed, self._time_of(missed)),
                      lambda a, executing=self.supervisor.previous.copy(): executing)
        proposal = np.zeros(3)

        def supervise(action: np.ndarray) -> np.ndarray:
            proposal[:] = action
            return self.supervisor.command(action, mode, step, self._dead_reckoned(now))

        self._act(self._observation(step, now), supervise)
        self._agent_step, self._proposal = step, proposal
        self._packets = self._packets[self._packet_index(step):]  # the older ones are done with
        return proposal

    def _act(self, obs: spaces.Observation, supervise: Callable[[np.ndarray], np.ndarray]) -> None:
        step = self.agent.prepare(obs)
        residual = None if self.agent.residual is None else self.agent.residual.act(step.actor_observation)
        self.agent.finish(residual, supervise)

    def _time_of(self, step: int) -> float:
        return self._start + step * self.dt

    # ------------------------------------------------------------------ ages and the log
    def _camera_age(self, now: float) -> float:
        """s since the newest accepted packet was captured (since the trial start while there is none)."""
        return now - (self._packets[-1].message.capture_stamp if self._packets else self._start)

    def _proprio_age(self, now: float) -> float:
        return now - (self._proprio_stamps[-1] if self._proprio_stamps else self._start)

    def _record(self, command: Command, inputs: list[dict], proposal, skipped: int, early: bool,
                computed: float) -> dict:
        """The tick's log record (``swingrl.rig.log``)."""
        stepped = proposal is not None and not early  # the agent acted at this tick
        agent = self.agent.last if stepped else None
        packet = self._packet_for(command.tick) if stepped else None
        return {
            "trial": self.trial, "start": self._start, "tick": command.tick, "time": command.stamp,
            "mode": command.mode, "inputs": inputs, "skipped_steps": skipped, "early": early,
            "camera_age": self._camera_age(command.stamp) if self._packets else None,
            "proprio_age": self._proprio_age(command.stamp) if self._proprio_stamps else None,
            "observation_age": command.tick - packet.step if stepped else None,
            "capture_stamp": packet.message.capture_stamp if stepped else None,
            **{name: None if agent is None else [float(x) for x in getattr(agent, name)]
               for name in ("state_estimate", "target", "base_action")},
            "residual": None if agent is None else [float(x) for x in agent.residual.as_array()],  # a_res (, c)
            "proposal": None if proposal is None else [float(x) for x in proposal],
            "command": list(command.velocity), "counters": dict(self.counters),
            "compute_time": computed, "lateness": command.stamp - self._time_of(command.tick),
        }


def _input_record(message, arrival: float, outcome: str) -> dict:
    fields_ = {f.name: getattr(message, f.name) for f in fields(message)}  # frozen, of floats and tuples: no copy
    return {"kind": KIND[type(message)], "arrival": arrival, "outcome": outcome, "message": fields_}


def _proprio_vector(message: Proprio) -> np.ndarray:
    """The 5-D proprioception of an observation: end-effector offset from the target (x, y) and velocity."""
    v = np.empty(spaces.PROPRIO_DIM)
    v[spaces.PROPRIO_EE_OFFSET] = message.ee_position[:2]
    v[spaces.PROPRIO_EE_VELOCITY] = message.ee_velocity
    return v
