"""`swingrl rig sim`: the MuJoCo simulation playing the rig, in its own process, across the wire.

The simulated rig plays one episode of a level (default L5, the rig's proxy, with optional injected loss) on the
shared rig clock (``RigClock``: real time, or accelerated ×k when both sides are told the same epoch and k). It is
robot and cameras: at every control boundary it publishes ``Proprio`` and ``Context`` of the true state, the
camera packet the level's channel delivers at that step, and the cameras' heartbeat (``CameraAlive``: the frame was
processed, delivered or lost), and it executes the newest valid ``Command`` it has received.

Where the delay comes from, so that the loop through the wire has the in-process loop's total delay:

* In process, observation t is taken at step t and the agent's command a_t comes back at once;
  ``HoistEnv.step(a_t)`` queues it and executes a_{t-1} during step t → t+1 (``ActuationLimits.latency_steps`` = 1,
  the rig's actuation latency). Command a_t moves the robot from step t+1 on: one period after observation t.
* Through the wire, step t is at rig time T_t = S + t·dt, S being the controller's tick 0 (announced in
  ``Trial(start)``); the controller ticks at T_t. The env's latency makes the state at T_t known once the
  command executing before it, a_{t-2}, is latched, so the rig can measure ahead: ``lead`` before T_t it latches
  the newest command it holds (a_{t-1}, sent at the previous tick), calls ``HoistEnv.step`` with it (which
  queues it and advances the physics t-1 → t with a_{t-2}) and publishes observation t stamped T_t. The tick at
  T_t sees it and sends a_t; the next latch takes it, and the env executes it during step t+1 → t+2: one period
  after observation t, as in process, with the same command at every step and every stamp on the step grid
  (proprio age 0, a packet captured at step c seen at age t − c, its end-effector entries from the proprio stamped
  T_c: the runtime rebuilds the env's observation bit for bit).
* The wire adds nothing as long as both sides keep time: the physics step and publish within ``lead``, the tick
  and its command's trip back within dt − ``lead``. A command that misses its latch makes a *late* step: the rig
  executes the older command it holds, one period more delay, as a real robot would (counted in the result's
  ``commands``, with the step in the trace).

Commands expire, and without a valid one the rig stops. ``lead`` before T_t the rig latches the newest command (by
stamp) that had *arrived* by then, computed for a tick no later than the step (its arrival on the rig clock, so a
simulator that itself runs late latches what a punctual one would have) and executes it during the period
T_t → T_{t+1} only if it is *valid* for that whole period:

* stamped in this trial (not before tick 0 − dt/2) and not after the latch (no command from the future);
* finite, with a lifetime ``valid_until − stamp`` of at most ``MAX_COMMAND_LIFETIME_PERIODS`` control periods;
* ``valid_until ≥ T_{t+1}``: never executed past its expiry. A healthy controller's command, stamped at T_{t−1}
  and valid for ``command_lifetime`` (0.3 s), is valid with a period to spare: one late or lost command is
  bridged, two are not.

With no valid command (none yet, expired, or one of a zero mode: fault, estop, idle, stop, wait) the rig commands
zero, and the robot's own acceleration limits (``ActuationLimits``: 1.0 m/s² horizontally, 0.5 m/s² vertically)
bring the end effector to rest. That is the rig's *stopping rule*, a controlled stop (IEC 60204-1 stop category 2):
at most max_speed / max_accel = 0.3 s from any speed the limits allow, so a controller that dies at rig time F
leaves the end effector at rest by F + 0.3 s (the expiry) + 0.3 s (the deceleration). A trial that has held no
valid motion command for ``abandon_after`` seconds ends there, judged ``abandoned``, instead of running to 60 s.

Faults the rig plays itself (``swingrl rig faults``; none by default), from ``fault_at`` rig seconds after tick 0
on: the ``cut`` streams are no longer published (a dead camera, a dead robot-state feed); this rig's clock reads
``skew`` seconds ahead (every stamp it sends, and its test of a command's expiry); ``flood`` copies of the newest
camera packet go out within ``flood_seconds`` of wall time, from a second thread (a runaway camera driver).

A camera packet is published at the step the channel delivers it (the env realises the episode's delay, noise and
bursty loss: the packet shown at step t was captured at step c_t), with ``capture_stamp`` = T_{c_t}, and only
when it is a new packet. The end-effector height (not in the 15-D task state, which is relative) comes from the
end-effector's kinematics.

Judgement: the trial runs to 60 s (``OPERATOR_SECONDS``, the paper's operator waited that long); the episode is
the benchmark's for its first 30 s (:func:`trial_scenario`). ``strict`` is the benchmark's rule
(``info["success_strict"]`` within the benchmark's horizon, a timeout after it); ``seated_60s`` is the operator's
(seated, broad success, within 60 s). On stdout, ``{"start": S}`` as one JSON line once tick 0 is announced (a
harness times its faults by it), then the result as one JSON line (also written to ``--out``, with the per-step
trace: the command executed, whether it was valid, its mode, and the end effector's true velocity at the step).

:func:`run_trial` runs one trial with both processes (``swingrl rig serve`` and ``swingrl rig sim``) on a fresh
loopback port and a shared epoch, for scripts and tests; :func:`play_in_process` plays the same trial without the
wire, to compare.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import tyro

from swingrl import spaces
from swingrl.episodes import BENCHMARK_SEED
from swingrl.levels import LEVEL_SPEC_HELP, Level, get_level, variant
from swingrl.options import MaybeFloat, MaybePath, shown_default
from swingrl.rig import messages
from swingrl.rig.config import MAX_COMMAND_LIFETIME_PERIODS, RigClock
from swingrl.rig.supervisor import ZERO_MODES
from swingrl.rig.transport import DEFAULT_ENDPOINT, DEFAULT_RIG, Link, decode_as
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.channel import ChannelRealisation
from swingrl.sim.config import EnvConfig
from swingrl.sim.core import validate_episode, validate_seed
from swingrl.sim.env import HoistEnv

OPERATOR_SECONDS = 60.0  # s: the paper's rig trials, judged seated by an operator within 60 s (Table IV)
START_PERIODS = 3  # tick 0 of a trial is announced this many control periods ahead
END_QUIET_PERIODS = 3  # control periods to wait for an idle command confirming the controller took the trial's end


@dataclass(frozen=True)
class SimRigConfig:
    level: Annotated[str, tyro.conf.arg(help=f"The level played: {LEVEL_SPEC_HELP}")] = "L5"
    injected_loss: float = 0.0
    """Bursty loss injected on top of L5's natural ~0.03 (paper Table IV: 0.3, 0.5); L5 only."""
    episode: int = 0
    """Episode index (a pure function of level, episode, seed)."""
    seed: int = BENCHMARK_SEED
    """Benchmark seed."""
    rig: str = DEFAULT_RIG
    """Rig name: messages travel under swingrl/<rig>/…"""
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Zenoh endpoints to connect to (the controller's --listen)."""
    listen: Annotated[tuple[str, ...], shown_default("none")] = ()
    """Zenoh endpoints to listen on (when the controller connects instead)."""
    epoch: MaybeFloat = None
    """The rig clock's epoch, a time.monotonic() reading both processes are given (default: now)."""
    time_scale: float = 1.0
    """Rig seconds per wall second (the controller must be given the same)."""
    lead: float = 0.5
    """How far ahead of each step the rig latches the command and publishes the step, in control periods, in
    (0, 1): the simulator's time budget (the command's trip back has the rest of the period)."""
    stop: bool = False
    """After the trial, tell the controller server to exit."""
    wait: float = 30.0
    """Wall seconds to wait for the controller to be subscribed before the trial."""
    out: MaybePath = None
    """Also write the result, with the per-step trace of executed commands, to this JSON file."""
    zenoh_config: MaybePath = None
    """A Zenoh JSON5 config (TLS, access control: `swingrl rig secure`); --listen and --connect override its own."""
    insecure: bool = False
    """Allow an endpoint off loopback without TLS (anyone who reaches it is obeyed)."""
    abandon_after: float = 3.0
    """End the trial (judged abandoned) once it has held no valid motion command for this many rig seconds: the
    controller died or latched a stop, and the end effector came to rest long before."""
    cut: Annotated[tuple[Literal["camera", "proprio", "context"], ...], shown_default("none")] = ()
    """Fault: stop publishing these streams from --fault-at on."""
    skew: float = 0.0
    """Fault: from --fault-at on, this rig's clock reads this many seconds ahead (every stamp it sends, and its
    test of a command's expiry)."""
    flood: int = 0
    """Fault: at --fault-at, publish this many copies of the newest camera packet within --flood-seconds."""
    flood_seconds: float = 3.0
    """Wall seconds the --flood is spread over."""
    fault_at: float = 1.0
    """Rig seconds after tick 0 at which --cut, --skew and --flood begin."""
    cameras: bool = False
    """Render the level's plate cameras (a level with cameras=N, e.g. L5:cameras=3) and publish their images for
    `swingrl rig perceive` instead of camera packets (offscreen GL: OSMesa; slow: give a --time-scale below 1)."""

    def faults(self) -> "RigFaults":
        return RigFaults(self.cut, self.skew, self.flood, self.flood_seconds, self.fault_at)


@dataclass(frozen=True)
class RigFaults:
    """The faults the simulated rig plays itself (module docstring); the default plays none."""

    cut: tuple[str, ...] = ()  # streams no longer published: camera, proprio, context
    skew: float = 0.0  # s this rig's clock reads ahead
    flood: int = 0  # copies of the newest camera packet published at once, from a second thread
    flood_seconds: float = 3.0  # wall seconds the flood is spread over
    at: float = 1.0  # rig seconds after tick 0 at which they begin

    def __post_init__(self):
        unknown = set(self.cut) - {"camera", "proprio", "context"}
        if unknown:
            raise ValueError(f"--cut takes camera, proprio or context, got {', '.join(sorted(unknown))}")
        if not math.isfinite(self.skew) or abs(self.skew) > OPERATOR_SECONDS:
            raise ValueError(f"--skew must be finite and at most {OPERATOR_SECONDS:g} s, got {self.skew}")
        if not 0 <= self.flood <= 1_000_000:
            raise ValueError(f"--flood must lie in 0 … 1000000 packets, got {self.flood}")
        if not 0 < self.flood_seconds <= OPERATOR_SECONDS:
            raise ValueError(f"--flood-seconds must lie in (0, {OPERATOR_SECONDS:g}] s, got {self.flood_seconds}")
        if not 0 <= self.at < OPERATOR_SECONDS:
            raise ValueError(f"--fault-at must lie in [0, {OPERATOR_SECONDS:g}) s, got {self.at}")

    @property
    def any(self) -> bool:
        return bool(self.cut or self.skew or self.flood)


def rig_level(level: str | Level, injected_loss: float = 0.0) -> Level:
    """The level played, with ``injected_loss`` (L5 only) on top of its natural loss."""
    level = get_level(level)
    if level.horizon:
        raise ValueError(f"level {level.name}: a rig trial runs to {OPERATOR_SECONDS:g} s and is judged at the "
                         "benchmark's horizon too; give the level without horizon=")
    return variant(level, injected_loss=injected_loss) if injected_loss else level


def trial_steps(control_dt: float) -> int:
    return round(OPERATOR_SECONDS / control_dt)


def trial_scenario(level: Level, episode: int, seed: int = BENCHMARK_SEED, config: EnvConfig = EnvConfig()):
    """The episode of (level, episode, seed) run on to 60 s: for its first ``config.episode_steps`` steps the
    benchmark's episode exactly (physics, wind, losses, capture steps and camera noise), then more of the same.

    A longer horizon draws the same physics, start and loss chain (fixed-size or sequential draws), but the camera
    noise is one block drawn after the losses (and turbulence one series over the horizon), so the first rows of
    those are taken from the benchmark's draw."""
    steps = trial_steps(config.control_dt)
    bench = scenario_lib.sample(level, episode, seed, horizon=config.episode_steps, control_dt=config.control_dt)
    long = scenario_lib.sample(level, episode, seed, horizon=steps, control_dt=config.control_dt)
    n, draws = config.episode_steps + 1, long.channel_draws
    if not np.array_equal(draws.lost[:n], bench.channel_draws.lost):  # scenario.sample's draws changed order
        raise RuntimeError(f"{level.name} episode {episode}: a longer horizon changed the loss draws")
    noise, wind = draws.noise.copy(), long.wind_xy.copy()
    noise[:n], wind[:n] = bench.channel_draws.noise, bench.wind_xy
    return dataclasses.replace(long, wind_xy=wind, channel_draws=ChannelRealisation(draws.lost, noise, draws.capture))


def trial_env(level: Level, config: EnvConfig = EnvConfig()) -> HoistEnv:
    """The env of a 60 s trial: ``config`` with the operator's horizon."""
    return HoistEnv(level, config=dataclasses.replace(config, episode_steps=trial_steps(config.control_dt)))


def judge(final_info: dict, steps: int, config: EnvConfig = EnvConfig()) -> dict:
    """The trial's outcome by the benchmark's rule and by the operator's, from the last step's ``info``."""
    in_benchmark = steps <= config.episode_steps
    return {
        "strict": bool(final_info["success_strict"]) if in_benchmark else False,
        "benchmark_failure": final_info["failure"] if in_benchmark else "timeout",
        "seated_60s": bool(final_info["success_broad"]),
        "failure": final_info["failure"],
        "steps": int(steps),
        "seconds": round(steps * config.control_dt, 6),
    }


def play_in_process(agent, level: str | Level, episode: int, seed: int = BENCHMARK_SEED,
                    injected_loss: float = 0.0) -> dict:
    """The same trial with ``agent`` stepped in this process (no wire, no clock): judged, with its commands and the
    observation age the agent saw at each step."""
    from swingrl.rollout import play

    level = rig_level(level, injected_loss)
    env = trial_env(level)
    log = play(env, agent, scenario=trial_scenario(level, episode, seed))
    return {**judge(log.infos[-1], log.length), "executed": [list(map(float, a)) for a in log.actions],
            "observation_age": [int(o["observation_age"][0]) for o in log.observations[:-1]]}


class _CommandInbox:
    """The commands received, with their arrival on the rig clock (the last ``HISTORY``), filled on the transport's
    thread. A command with a non-finite number is counted as malformed and dropped."""

    HISTORY = 64  # commands kept: 6.4 s of ticks, far more than a latch looks back

    def __init__(self):
        self._lock = threading.Lock()
        self._arrived: collections.deque = collections.deque(maxlen=self.HISTORY)  # (arrival, command)
        self.newest: messages.Command | None = None
        self.received = self.malformed = 0

    def on_payload(self, kind: str, payload: bytes, arrival: float) -> None:
        try:
            command = decode_as(kind, payload)
            if not messages.finite(command):
                raise messages.MessageError("a command with a non-finite number")
        except messages.MessageError as err:
            with self._lock:
                self.malformed += 1
            print(f"swingrl rig sim: malformed command ({err})", file=sys.stderr)
            return
        with self._lock:
            self.received += 1
            self._arrived.append((arrival, command))
            if self.newest is None or command.stamp > self.newest.stamp:
                self.newest = command

    def latest(self, arrived_by: float = math.inf, max_tick: float = math.inf) -> messages.Command | None:
        """The newest command (by stamp) of those that arrived by rig time ``arrived_by`` and were computed for a
        tick no later than ``max_tick``: what a rig keeping time holds at its latch for step ``max_tick``, even
        when this process wakes late to it (a command that arrived after the latch, or one from a later tick, is
        never what a punctual rig would have executed)."""
        with self._lock:
            best = None
            for arrival, command in self._arrived:
                if (arrival <= arrived_by and command.tick <= max_tick
                        and (best is None or command.stamp > best.stamp)):
                    best = command
            return best


def step_messages(env: HoistEnv, obs: dict, info: dict, stamp_of, t: int, last_capture: int) -> tuple[list, int]:
    """What the rig sends at step t: context, the delivered camera packet if it is a new one (not captured at
    ``last_capture``), and proprio; and the packet's capture step. ``stamp_of(step)`` is the rig time of a step."""
    state = info["state"]
    qpos, qvel, _ = env.core.joint_state(0)
    height = env.core.end_effector.kinematics(qpos.tolist(), qvel.tolist())[0][2]
    xi = [float(v) for v in obs["context"]]
    sent = [messages.Context(stamp_of(t), xi[0], xi[1], (xi[2], xi[3]))]
    capture = int(obs["capture_step"][0])
    if capture != last_capture:
        sent.append(messages.CameraPacket.from_state(stamp_of(capture), obs["packet"]))
    sent.append(messages.CameraAlive(stamp_of(t)))  # the cameras processed step t's frame, delivered or lost
    x, y = (float(v) for v in state[spaces.EE_OFFSET])
    sent.append(messages.Proprio(stamp_of(t), (x, y, float(height)),
                                 tuple(float(v) for v in state[spaces.EE_VELOCITY])))
    return sent, capture


def trial_messages(agent, level: str | Level, episode: int, seed: int = BENCHMARK_SEED,
                   injected_loss: float = 0.0) -> list[list]:
    """The messages the rig sends at each step of a trial that ``agent`` plays in process, stamped with tick 0 at
    rig time 0: what a wire that keeps time carries (benchmarks replay it to a controller)."""
    level = rig_level(level, injected_loss)
    env = trial_env(level)
    obs, info = env.reset(options={"scenario": trial_scenario(level, episode, seed)})
    agent.reset(obs)
    stream, capture, done, t = [], -1, False, 0
    while True:
        sent, capture = step_messages(env, obs, info, lambda step: step * env.config.control_dt, t, capture)
        stream.append(sent)
        if done:
            return stream
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        done, t = terminated or truncated, t + 1


class CameraImages:
    """The plate cameras of a level with cameras=N, rendered at every step and published as images after the
    level's delay (processing and transport, as the geometric channel models them): what ``swingrl rig perceive``
    turns into packets. Frame t's images go out at step t + d, stamped with T_t; a camera blinded from
    ``blind=T`` on sends nothing."""

    def __init__(self, env: HoistEnv, level: Level):
        from swingrl.sim import cameras as cam
        from swingrl.sim.camera_render import CameraRenderer

        self.env, self.delay = env, int(env.scenario.channel.delay)
        self.blind_step = level.blind_step(env.config.control_dt)
        self.renderer = CameraRenderer(env.scenario.physical, cam.plate_cameras(level.cameras), cam.tag_layout(),
                                       env.config.physics, env.config.end_effector)
        self._pending: dict[int, list] = {}

    def capture(self, t: int) -> None:
        _, data = self.env.core.mj_data(0)
        self._pending[t] = self.renderer.render(data.qpos)

    def due(self, t: int) -> tuple[int, list] | None:
        """(capture step, grey images) to publish at step t."""
        import cv2

        images = self._pending.pop(t - self.delay, None)
        if images is None:
            return None
        return t - self.delay, [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in images]

    def close(self) -> None:
        self.renderer.close()


def play_trial(link: Link, inbox: _CommandInbox, clock: RigClock, level: Level, episode: int, seed: int,
               lead: float, config: EnvConfig = EnvConfig(), faults: RigFaults = RigFaults(),
               abandon_after: float = math.inf, on_start=None, cameras: bool = False) -> tuple[dict, list[dict]]:
    """One trial on the rig clock (module docstring): the judged result and the per-step trace. ``on_start(S)`` is
    called once tick 0 (rig time S) has been announced. ``cameras``: publish rendered images (``CameraImages``)
    in place of camera packets and heartbeats."""
    from swingrl.rig.images import encode_image

    dt = config.control_dt
    env = trial_env(level, config)
    obs, info = env.reset(options={"scenario": trial_scenario(level, episode, seed, config)})
    images = CameraImages(env, level) if cameras else None
    start = math.ceil(clock.now() / dt + START_PERIODS) * dt  # the controller's tick 0, on the 10 Hz grid
    published = {"proprio": 0, "context": 0, "camera": 0, "camera_alive": 0, "flood": 0, "image": 0}
    fault_step = math.ceil(round(faults.at / dt, 9))  # the first step the rig's own faults apply to
    lifetime = MAX_COMMAND_LIFETIME_PERIODS * dt + 1e-9
    flood: _Flood | None = None

    def stamp_of(step: int) -> float:
        return start + step * dt

    def skew(step: int) -> float:  # how far this rig's clock reads ahead at a step
        return faults.skew if step >= fault_step else 0.0

    def publish(t: int, last_capture: int) -> int:
        nonlocal flood
        sent, capture = step_messages(env, obs, info, lambda step: stamp_of(step) + skew(step), t, last_capture)
        cut_camera = t >= fault_step and "camera" in faults.cut
        if images is not None:  # the cameras' images stand in for the packets and the heartbeat
            sent = [m for m in sent if messages.KIND[type(m)] not in ("camera", "camera_alive")]
            images.capture(t)
            due = images.due(t)
            if due is not None and not cut_camera:
                step, frames = due
                for k, frame in enumerate(frames):
                    if images.blind_step is not None and k == 0 and step >= images.blind_step:
                        continue
                    link.send_payload("image", encode_image(k, stamp_of(step) + skew(step), frame))
                    published["image"] += 1
        for message in sent:
            kind = messages.KIND[type(message)]
            if t >= fault_step and (kind in faults.cut or kind == "camera_alive" and "camera" in faults.cut):
                continue  # a cut camera neither delivers packets nor beats
            link.send(message)
            published[kind] += 1
            if kind == "camera" and faults.flood and flood is None and t >= fault_step:
                flood = _Flood(link, message, faults.flood, faults.flood_seconds)
                flood.start()
        return capture

    link.send(messages.Trial(start, "start"))
    if on_start is not None:
        on_start(start)
    trace, modes, t, done, ended, invalid, still = [], {}, 0, False, "episode", 0, 0
    try:
        clock.sleep_until(stamp_of(0) - lead * dt)
        capture = publish(0, -1)
        while not done:
            t += 1
            latch = stamp_of(t) - lead * dt
            clock.sleep_until(latch)
            command = inbox.latest(arrived_by=latch, max_tick=t - 1)  # the command a punctual rig latches
            ours = command is not None and command.stamp >= start - 0.5 * dt  # sent in this trial
            valid = (ours and command.stamp <= latch + skew(t) and command.valid_until - command.stamp <= lifetime
                     and command.valid_until >= stamp_of(t + 1) + skew(t))  # valid to the end of its period
            motion = valid and command.mode not in ZERO_MODES
            velocity = command.velocity if motion else (0.0, 0.0, 0.0)
            if valid:
                modes[command.mode] = modes.get(command.mode, 0) + 1
            invalid += int(ours and not valid)
            still = 0 if motion else still + 1
            trace.append({"step": t - 1, "tick": command.tick if valid else None, "velocity": list(velocity),
                          "valid": valid, "mode": command.mode if ours else None,
                          "ee_velocity": [float(v) for v in info["state"][spaces.EE_VELOCITY]]})
            obs, _, terminated, truncated, info = env.step(np.asarray(velocity))
            done = terminated or truncated
            capture = publish(t, capture)
            if not done and still * dt >= abandon_after - 1e-9:
                done, ended = True, "abandoned"
    finally:
        if flood is not None:
            flood.stopped.set()
            flood.join()
            published["flood"] = flood.sent
        if images is not None:
            images.close()
    clock.sleep_until(stamp_of(t) + 0.5 * dt)  # the tick that reads the last step has run
    _end(link, inbox, clock, dt)
    if ended == "abandoned":  # no outcome of its own: the episode did not end
        info = {**info, "success_strict": False, "success_broad": False, "failure": "abandoned"}
    on_time = sum(entry["tick"] == entry["step"] for entry in trace)
    missing = sum(entry["tick"] is None for entry in trace)  # steps without a valid command
    return {
        "level": level.name, "episode": int(episode), "seed": int(seed), **judge(info, t, config), "ended": ended,
        "premature_contact": bool(info["premature_contact"]),
        "commands": {"on_time": on_time, "late": len(trace) - on_time - missing, "missing": missing,
                     "invalid": invalid, "received": inbox.received, "malformed": inbox.malformed, "modes": modes},
        "published": published, "start": start, "time_scale": clock.scale, "lead": lead,
        **({"faults": dataclasses.asdict(faults)} if faults.any else {}),
    }, trace


class _Flood(threading.Thread):
    """``count`` copies of one camera packet, evenly over ``seconds`` of wall time; stops early when told."""

    def __init__(self, link: Link, packet: messages.CameraPacket, count: int, seconds: float):
        super().__init__(name="flood", daemon=True)
        self._link, self._payload = link, messages.encode(packet)
        self._count, self._seconds = count, seconds
        self.stopped, self.sent = threading.Event(), 0

    def run(self) -> None:
        began = time.monotonic()
        for i in range(self._count):
            if self.stopped.is_set():
                return
            delay = began + i * self._seconds / self._count - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self._link.send_payload("camera", self._payload)
            self.sent += 1


def _end(link: Link, inbox: _CommandInbox, clock: RigClock, dt: float, timeout: float = 30.0) -> None:
    """Send ``Trial(end)`` until the controller's commands say it is idle (tick -1, stamped after the end was
    sent), resending every few periods: a message put just before this process exits could be lost, and the
    server would then run the trial on until the next one. A controller that sent nothing meanwhile is gone (a
    live one sends a command every tick): there is nothing to end."""
    deadline = time.monotonic() + timeout
    while True:
        heard, sent = inbox.received, clock.now()
        link.send(messages.Trial(sent, "end"))
        clock.sleep_until(sent + END_QUIET_PERIODS * dt)
        newest = inbox.latest()
        if (newest is not None and newest.tick == -1 and newest.stamp > sent) or inbox.received == heard:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"the controller still runs the trial {timeout:g} s after the trial's end")


def main(cfg: SimRigConfig) -> int:
    level = rig_level(cfg.level, cfg.injected_loss)
    validate_episode(cfg.episode, "--episode")
    validate_seed(cfg.seed, "--seed")
    if not 0.0 < cfg.lead < 1.0:
        raise ValueError(f"--lead must lie in (0, 1) control periods, got {cfg.lead}")
    if not cfg.abandon_after > 0:
        raise ValueError(f"--abandon-after must be positive (inf: never), got {cfg.abandon_after}")
    faults = cfg.faults()
    if cfg.cameras and not level.cameras:
        raise ValueError(f"--cameras renders the level's plate cameras: give a level with cameras=N (from L3), e.g. "
                         f"{level.name.split(':')[0]}:cameras=3, not {level.name}")
    clock = RigClock(time.monotonic() if cfg.epoch is None else cfg.epoch, cfg.time_scale)
    inbox = _CommandInbox()
    with Link(cfg.rig, listen=cfg.listen, connect=cfg.connect,
              sends=("proprio", "camera", "camera_alive", "context", "trial") + (("image",) if cfg.cameras else ()),
              receives=("command",), on_payload=inbox.on_payload, clock=clock.now, zenoh_config=cfg.zenoh_config,
              insecure=cfg.insecure) as link:
        try:
            for kind in ("trial", "proprio"):
                link.wait_for_receiver(kind, cfg.wait)
        except TimeoutError as err:  # a user error: nothing to play against
            raise ValueError(f"{err}: is `swingrl rig serve` running on {', '.join(cfg.connect + cfg.listen)}?")
        if cfg.cameras:
            link.wait_for_receiver("image", cfg.wait)  # `swingrl rig perceive` is up
        result, trace = play_trial(link, inbox, clock, level, cfg.episode, cfg.seed, cfg.lead, faults=faults,
                                   abandon_after=cfg.abandon_after, cameras=cfg.cameras,
                                   on_start=lambda start: print(json.dumps({"start": start}), flush=True))
        if cfg.stop:
            link.send_until_unsubscribed(messages.Trial(clock.now(), "stop"), cfg.wait)
    result["injected_loss"] = cfg.injected_loss
    print(json.dumps(result), flush=True)
    if cfg.out is not None:
        cfg.out.write_text(json.dumps({**result, "trace": trace}, indent=1) + "\n")
    return 0


# ---------------------------------------------------------------------------------------------- both processes
def free_endpoint(protocol: str = "tcp") -> str:
    """A loopback endpoint (``tcp``, or ``tls`` over TCP) on a port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{protocol}/127.0.0.1:{s.getsockname()[1]}"


def rig_command(name: str, *args, python: str | Path = sys.executable) -> list[str]:
    """The argument list that runs `swingrl rig NAME ARGS…` with ``python`` (default: this interpreter)."""
    return [str(python), "-m", "swingrl.cli", "rig", name, *(str(a) for a in args)]


class ServerProcess:
    """`swingrl rig serve` in its own process, listening on ``endpoint``. Its stderr goes to a file (a pipe nobody
    reads while it runs could fill and stall it); :meth:`finish` returns its summary, the last stdout line."""

    def __init__(self, bundle: str | Path, endpoint: str, epoch: float, time_scale: float, log_path=None,
                 out=None, ticks: int | None = None, rig: str = DEFAULT_RIG, priority: int = 0,
                 zenoh_config: str | Path | None = None, insecure: bool = False, python: str | Path = sys.executable):
        """``python``: the interpreter to run it with (another install's, e.g. the rig extra's alone)."""
        args = ["--bundle", bundle, "--listen", endpoint, "--epoch", repr(epoch), "--time-scale", time_scale,
                "--rig", rig, "--priority", priority] + (["--insecure"] if insecure else [])
        for flag, value in (("--log", log_path), ("--out", out), ("--ticks", ticks), ("--zenoh-config", zenoh_config)):
            if value is not None:
                args += [flag, value]
        self._stderr = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(rig_command("serve", *args, python=python), stdout=subprocess.PIPE,
                                        stderr=self._stderr, text=True)

    def finish(self, timeout: float = 60.0) -> dict:
        """Wait for the server to stop (told by a message, or by its tick count); its summary. A failure raises;
        a server still running after ``timeout`` s is terminated first."""
        try:
            stdout, _ = self.process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise RuntimeError(f"swingrl rig serve did not stop within {timeout:g} s: {self.errors()}") from None
        if self.process.returncode != 0:
            raise RuntimeError(f"swingrl rig serve failed ({self.process.returncode}): {self.errors()}")
        return json.loads(stdout.strip().splitlines()[-1])

    def kill(self) -> None:
        """Stop it now if it still runs (SIGTERM: it still closes its log and session)."""
        if self.process.poll() is None:
            self.process.terminate()
            self.process.communicate(timeout=30)

    def errors(self) -> str:
        """The end of what it wrote to stderr."""
        self._stderr.seek(0)
        return self._stderr.read().strip()[-2000:]


def run_sim(endpoint: str, epoch: float, time_scale: float, level: str, episode: int, injected_loss: float = 0.0,
            stop: bool = False, out=None, rig: str = DEFAULT_RIG, timeout: float = 300.0,
            zenoh_config: str | Path | None = None, insecure: bool = False, listen: str | None = None,
            cameras: bool = False) -> dict:
    """`swingrl rig sim` in its own process, connecting to ``endpoint`` (and listening on ``listen``, for
    ``swingrl rig perceive``): its judged result (a failure raises)."""
    args = ["--level", level, "--injected-loss", injected_loss, "--episode", episode, "--connect", endpoint,
            "--epoch", repr(epoch), "--time-scale", time_scale, "--rig", rig, "--stop" if stop else "--no-stop"]
    args += ["--insecure"] if insecure else []
    args += (["--listen", listen] if listen else []) + (["--cameras"] if cameras else [])
    for flag, value in (("--out", out), ("--zenoh-config", zenoh_config)):
        if value is not None:
            args += [flag, value]
    done = subprocess.run(rig_command("sim", *args), capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(f"swingrl rig sim failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def bundle_of(method_or_bundle: str | Path, workdir: Path) -> Path:
    """A bundle directory as it is, or a learned method exported into ``workdir``."""
    from swingrl.rig.bundle import CONTROLLER_FILE, export

    path = Path(method_or_bundle)
    if (path / CONTROLLER_FILE).is_file():
        return path
    return export(str(method_or_bundle), workdir / "bundle")


def run_trial(method_or_bundle: str | Path, level: str = "L5", episode: int = 0, injected_loss: float = 0.0,
              time_scale: float = 1.0, log_path: str | Path | None = None,
              zenoh_configs: tuple[str | Path | None, str | Path | None] = (None, None), protocol: str = "tcp",
              insecure: bool = False) -> dict:
    """One trial through the wire: the controller (a bundle, or a learned method exported for it) in one process,
    the simulated rig in another, on a fresh loopback port (``protocol``: ``tls`` with ``swingrl rig secure``'s
    configurations) and a shared epoch; ``zenoh_configs`` are the controller's and the rig's ``--zenoh-config``.
    The rig's judged result, with the controller's counters for the trial and the server's timing summary."""
    with tempfile.TemporaryDirectory() as tmp:
        bundle = bundle_of(method_or_bundle, Path(tmp))
        endpoint, epoch = free_endpoint(protocol), time.monotonic()
        server = ServerProcess(bundle, endpoint, epoch, time_scale, log_path, zenoh_config=zenoh_configs[0],
                               insecure=insecure)
        try:
            result = run_sim(endpoint, epoch, time_scale, level, episode, injected_loss, stop=True,
                             zenoh_config=zenoh_configs[1], insecure=insecure)
        except BaseException:
            server.kill()
            raise
        summary = server.finish()
    server_keys = ("ticks", "missed_deadlines", "malformed", "latency_ms", "work_ms")
    return {**result, "controller": summary["trials"][-1]["counters"], "server": {k: summary[k] for k in server_keys}}
