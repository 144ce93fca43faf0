"""`swingrl rig faults`: scripted faults played on the simulated rig through the wire, and what came of each.

Every fault is one trial of an L5 tuning episode (``swingrl.episodes.TUNING``, never a benchmark episode): a fresh
``swingrl rig serve`` process (the exported bundle; its MCAP log in ``OUT/logs/``) and ``swingrl rig sim`` in
another, on loopback Zenoh with the clock accelerated ×k; the fault begins ``fault_at`` rig seconds after tick 0,
mid-descent. Durations are rig seconds (at ×5 a 2 s stall is 0.4 s of wall time), except the flood's.

=============== ======================================================================================================
fault           what is done
=============== ======================================================================================================
none            nothing: the healthy trial, for reference
kill            the server is killed (SIGKILL): no final command, its log cut wherever the kill left it
stall           the server is stopped (SIGSTOP) for ``stall`` s, then continued (SIGCONT)
network         the rig reaches the server through a loopback TCP relay (:class:`Relay`) that stops forwarding for
                ``network_cut`` s: what is sent meanwhile arrives late, in a burst, as TCP delivers it after a cut
camera-cut      the rig stops publishing camera packets
proprio-cut     the rig stops publishing proprioception
skew            the rig's clock reads ``skew`` s ahead: every stamp it sends, and its test of a command's expiry
rogue           a third peer on the bus (on the unsecured loopback bus it may publish anything): an e-stop engaged
                (standing for the operator's), released 1 s later by the rogue, ten forged camera packets from 1.5 s
                on (the payload shown 5 cm from where it is), and ``trial stop`` at 3 s
flood           the rig publishes ``flood`` copies of its newest camera packet within ``flood_seconds`` of wall time
=============== ======================================================================================================

Per fault (``OUT/faults.jsonl``, one JSON line each; an interrupted run resumes: a fault already recorded is not
played again), from the rig's per-step trace, the server's exit and its log:

* *detected*: what reacted, and when after the fault: the rig's expiry (it held no valid command), the controller's
  mode (any but ``run``), the controller's counters (refused inputs, clock jumps, …, from the last tick logged);
* *at rest*: from the fault to the first step at which the end effector's true velocity is below ``REST_SPEED``
  (1 mm/s) on every axis;
* *peaks and limits*: the largest commanded speed per axis (the valid motion commands the rig executed) and the
  largest executed one (the end effector's true velocity); a limit is exceeded when a commanded speed passes the
  supervisor's ``max_speed``, a change between consecutive motion commands passes ``max_accel`` × dt, or the true
  velocity passes the actuation limits by more than ``SERVO_SLACK`` (the servo's tracking error under the
  swinging payload);
* premature pin contact, the outcome (seated strictly, seated, a failure, or abandoned), and whether the server's
  MCAP log reads back (:func:`swingrl.rig.log.read_log` recovers a log cut by a kill).

The aim each fault is held to: the trial completes with the payload seated, or the end effector is at rest within
``REST_WITHIN`` (1 s) of the fault. ``OUT/REPORT.md`` tabulates it all.
"""

from __future__ import annotations

import json
import math
import os
import queue
import selectors
import signal
import socket
import subprocess
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from swingrl.episodes import BENCHMARK_SEED, TUNING
from swingrl.rig import messages
from swingrl.rig.config import RigClock
from swingrl.rig.simrig import RigFaults, ServerProcess, bundle_of, free_endpoint, rig_command, rig_level
from swingrl.rig.transport import Link
from swingrl.sim.config import ActuationLimits, EnvConfig

FAULTS = {
    "none": "nothing (the healthy trial)",
    "kill": "server killed (SIGKILL)",
    "stall": "server stopped (SIGSTOP) for {stall:g} s",
    "network": "network cut for {network_cut:g} s (relay holds the bytes)",
    "camera-cut": "camera stream cut",
    "proprio-cut": "proprioception cut",
    "skew": "rig clock {skew:+g} s",
    "rogue": "rogue peer: e-stop release, forged packets, trial stop",
    "flood": "{flood} camera packets in {flood_seconds:g} s",
}
FaultName = Literal["none", "kill", "stall", "network", "camera-cut", "proprio-cut", "skew", "rogue", "flood"]
RECORDS_FILE, REPORT_FILE = "faults.jsonl", "REPORT.md"
REST_SPEED = 1e-3  # m/s per axis: the end effector is at rest below it
REST_WITHIN = 1.0  # s of rig time from the fault: the aim
SERVO_SLACK = 2e-3  # m/s: how far the true velocity may pass an actuation limit (the servo's tracking error)
ROGUE_RELEASE, ROGUE_FORGE, ROGUE_STOP = 1.0, 1.5, 3.0  # s after the fault (the e-stop engage): the rogue's acts
FORGED_PACKETS, FORGED_OFFSET = 10, 0.05  # forged camera packets, one per period; m the payload is shown off
_CUT = {"camera-cut": "camera", "proprio-cut": "proprio"}
NO_COMMAND = "no valid command"  # what the rig holds at a step without a valid command
MOTION_MODES = ("run", "hold")  # the modes whose command moves the end effector


@dataclass(frozen=True)
class FaultsConfig:
    out: Path = Path("results/rig_faults")
    """Results directory: faults.jsonl, traces/, logs/, bundle/, REPORT.md."""
    bundle: str = "swingrl"
    """A learned method (exported once into OUT/bundle) or a bundle directory."""
    level: str = "L5"
    """The level played (the rig's proxy)."""
    episodes: tuple[int, ...] = (TUNING.start + 40,)
    """Episodes played, each with every fault: tuning episodes (10000-99999), never benchmark ones."""
    faults: tuple[FaultName, ...] = tuple(FAULTS)
    """The faults played, one trial each."""
    fault_at: float = 1.0
    """Rig seconds after tick 0 at which each fault begins: mid-descent (the shipped controller descends from
    tick 0 and seats these episodes in 6-10 s; at 1 s the end effector moves at about 0.1 m/s)."""
    time_scale: float = 5.0
    """Rig seconds per wall second on both sides."""
    stall: float = 2.0
    """Rig seconds the stalled server stays stopped."""
    network_cut: float = 1.0
    """Rig seconds the relay forwards nothing."""
    skew: float = 2.0
    """Seconds the skewed rig clock reads ahead."""
    flood: int = 20_000
    """Camera packets of the flood."""
    flood_seconds: float = 3.0
    """Wall seconds the flood is sent within."""
    abandon_after: float = 3.0
    """The rig ends a trial once it has held no valid motion command for this many rig seconds (the flood's trial
    waits for the flood's end on top)."""

    def validate(self) -> None:
        """ValueError, in one line, for settings no fault trial can run with (before any work)."""
        rig_level(self.level)
        if not self.episodes or not self.faults:
            raise ValueError("give at least one --episodes and one --faults")
        for episode in self.episodes:
            if episode not in TUNING:
                raise ValueError(f"--episodes {episode}: fault trials play tuning episodes "
                                 f"({TUNING.start}-{TUNING.stop - 1}), not benchmark or training ones")
        if not 0 < self.time_scale <= 20:
            raise ValueError(f"--time-scale must lie in (0, 20], got {self.time_scale}")
        if not 0 <= self.fault_at <= 20:
            raise ValueError(f"--fault-at must lie in [0, 20] rig seconds, got {self.fault_at}")
        RigFaults(skew=self.skew, flood=self.flood, flood_seconds=self.flood_seconds, at=self.fault_at)
        if not self.abandon_after > 0:
            raise ValueError(f"--abandon-after must be positive, got {self.abandon_after}")
        for name in ("stall", "network_cut"):
            if not 0 < getattr(self, name) <= 10:
                flag = f"--{name.replace('_', '-')}"
                raise ValueError(f"{flag} must lie in (0, 10] rig seconds, got {getattr(self, name)}")

    def describe(self, fault: str) -> str:
        return FAULTS[fault].format(**asdict(self))


# ---------------------------------------------------------------------------------------------- the relay
class Relay:
    """A loopback TCP relay to ``127.0.0.1:port`` that can stop forwarding for a while (:meth:`cut`). Bytes sent
    meanwhile wait in the sockets' buffers and arrive when it resumes, as TCP delivers them after a cable is
    plugged back in. One thread; it ends on :meth:`close`."""

    def __init__(self, port: int):
        self._target = ("127.0.0.1", port)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ)
        self._peers: dict[socket.socket, socket.socket] = {}
        self._resume = 0.0  # time.monotonic() until which nothing is forwarded
        self._closed = threading.Event()
        self.forwarded = 0  # bytes
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def cut(self, seconds: float) -> None:
        """Forward nothing for ``seconds`` of wall time from now."""
        self._resume = time.monotonic() + seconds

    def _run(self) -> None:
        while not self._closed.is_set():
            pause = self._resume - time.monotonic()
            if pause > 0:
                time.sleep(min(pause, 0.01))
                continue
            for key, _ in self._selector.select(timeout=0.01):
                if key.fileobj is self._listener:
                    self._accept()
                else:
                    self._forward(key.fileobj)

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except BlockingIOError:
            return
        try:
            upstream = socket.create_connection(self._target, timeout=1.0)
        except OSError:  # nobody listens there yet: the client retries
            client.close()
            return
        for a, b in ((client, upstream), (upstream, client)):
            a.setblocking(True)
            a.settimeout(5.0)
            a.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._peers[a] = b
            self._selector.register(a, selectors.EVENT_READ)

    def _forward(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(65536)
            if data:
                self._peers[sock].sendall(data)
                self.forwarded += len(data)
                return
        except OSError:
            pass
        self._drop(sock)

    def _drop(self, sock: socket.socket) -> None:
        for s in (sock, self._peers.get(sock)):
            if s is not None and s in self._peers:
                self._selector.unregister(s)
                del self._peers[s]
                s.close()

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=5.0)
        for sock in list(self._peers):
            self._drop(sock)
        self._selector.close()
        self._listener.close()

    def __enter__(self) -> "Relay":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------- one fault trial
class _SimProcess:
    """`swingrl rig sim` in its own process: the trial's start as soon as it is announced, then its result."""

    def __init__(self, args: list):
        self._stderr = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(rig_command("sim", *args), stdout=subprocess.PIPE, stderr=self._stderr,
                                        text=True)
        self._lines: queue.SimpleQueue = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:  # ends when the process closes its stdout
            self._lines.put(line)
        self._lines.put(None)

    def start(self, timeout: float) -> float:
        """The rig time of the trial's tick 0 (its ``{"start": S}`` line)."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                raise RuntimeError(f"swingrl rig sim exited before its trial started: {self.errors()}")
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict) and "start" in record:
                return float(record["start"])
        raise RuntimeError(f"swingrl rig sim did not start a trial within {timeout:g} s: {self.errors()}")

    def result(self, timeout: float) -> dict:
        """The judged result (its last stdout line); a failure raises."""
        self.process.wait(timeout=timeout)
        self._reader.join(timeout=10)
        lines = []
        while not self._lines.empty():
            line = self._lines.get()
            if line is not None and line.strip():
                lines.append(line)
        if self.process.returncode != 0 or not lines:
            raise RuntimeError(f"swingrl rig sim failed ({self.process.returncode}): {self.errors()}")
        return json.loads(lines[-1])

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=30)

    def errors(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().strip()[-2000:]


def _sim_args(cfg: FaultsConfig, fault: str, episode: int, endpoint: str, epoch: float, trace: Path) -> list:
    args = ["--level", cfg.level, "--episode", episode, "--connect", endpoint, "--epoch", repr(epoch),
            "--time-scale", cfg.time_scale, "--stop", "--out", trace, "--fault-at", cfg.fault_at,
            "--abandon-after", cfg.abandon_after + (cfg.flood_seconds * cfg.time_scale if fault == "flood" else 0)]
    if fault in _CUT:
        args += ["--cut", _CUT[fault]]
    elif fault == "skew":
        args += ["--skew", cfg.skew]
    elif fault == "flood":
        args += ["--flood", cfg.flood, "--flood-seconds", cfg.flood_seconds]
    return args


def _forged_packet(cfg: FaultsConfig, bundle: Path, episode: int, at: float) -> messages.CameraPacket:
    """What an informed rogue forges: the packet the rig would show about ``at`` s after tick 0 (the same episode
    played in process), with the payload shown ``FORGED_OFFSET`` further along x."""
    from swingrl.rig.bundle import load_bundle
    from swingrl.rig.simrig import trial_messages

    stream = trial_messages(load_bundle(bundle).make_agent(), cfg.level, episode, BENCHMARK_SEED)
    step = min(round(at / EnvConfig().control_dt), len(stream) - 1)
    packet = next(m for sent in reversed(stream[:step + 1]) for m in sent if isinstance(m, messages.CameraPacket))
    return replace(packet, swing_offset=(packet.swing_offset[0] + FORGED_OFFSET, packet.swing_offset[1]),
                   payload_offset=(packet.payload_offset[0] + FORGED_OFFSET, packet.payload_offset[1]))


def _inject(fault: str, cfg: FaultsConfig, clock: RigClock, at: float, server: ServerProcess, relay, rogue,
            forged) -> list[dict]:
    """Play the harness's side of a fault from rig time ``at``; what was done, when (rig time)."""
    done = []

    def act(name: str, when: float, action) -> None:
        clock.sleep_until(when)
        action()
        done.append({"what": name, "time": clock.now()})

    if fault == "kill":
        act("SIGKILL", at, server.process.kill)
    elif fault == "stall":
        act("SIGSTOP", at, lambda: os.kill(server.process.pid, signal.SIGSTOP))
        act("SIGCONT", at + cfg.stall, lambda: os.kill(server.process.pid, signal.SIGCONT))
    elif fault == "network":
        act("relay cut", at, lambda: relay.cut(cfg.network_cut / cfg.time_scale))
    elif fault == "rogue":
        def forge() -> None:
            packet = replace(forged.pattern, capture_stamp=clock.now())
            rogue.send(packet)
            forged.sent.append(packet)

        act("e-stop engaged", at, lambda: rogue.send(messages.EStop(clock.now(), True)))
        act("e-stop released by the rogue", at + ROGUE_RELEASE, lambda: rogue.send(messages.EStop(clock.now(), False)))
        for i in range(FORGED_PACKETS):
            act("forged camera packet", at + ROGUE_FORGE + 0.1 * i, forge)
        act("trial stop", at + ROGUE_STOP, lambda: rogue.send(messages.Trial(clock.now(), "stop")))
    return done


@dataclass
class _Forgery:
    pattern: messages.CameraPacket  # what the rogue shows (its capture stamp set when sent)
    sent: list  # the packets sent


def play_fault(cfg: FaultsConfig, fault: str, episode: int, bundle: Path, log: Path | None = None,
               trace: Path | None = None) -> dict:
    """One fault trial (module docstring): its record. Every process and socket it opens is closed, also on
    failure."""
    from swingrl.rig.bundle import load_bundle

    began = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        trace = trace or Path(tmp) / "trace.json"
        log = log or Path(tmp) / "server.mcap"
        for path in (trace, log):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.unlink(missing_ok=True)
        forged = _Forgery(_forged_packet(cfg, bundle, episode, cfg.fault_at + ROGUE_FORGE), []) \
            if fault == "rogue" else None
        endpoint, epoch = free_endpoint(), time.monotonic()
        clock = RigClock(epoch, cfg.time_scale)
        server = ServerProcess(bundle, endpoint, epoch, cfg.time_scale, log_path=log)
        relay = rogue = sim = None
        try:
            relay = Relay(int(endpoint.rsplit(":", 1)[1])) if fault == "network" else None
            if fault == "rogue":
                rogue = Link(connect=[endpoint], sends=("estop", "camera", "trial"))
                rogue.wait_for_receiver("estop", 60)
            sim = _SimProcess(_sim_args(cfg, fault, episode, relay.endpoint if relay else endpoint, epoch, trace))
            start = sim.start(timeout=120)
            done = _inject(fault, cfg, clock, start + cfg.fault_at, server, relay, rogue, forged)
            result = sim.result(timeout=300)
        finally:
            if server.process.poll() is None:
                os.kill(server.process.pid, signal.SIGCONT)  # a stalled server must run to be stopped
            if sim is not None:
                sim.kill()
        try:
            ending = _server_exit(server)
        finally:
            server.kill()
            for closing in (relay, rogue):
                if closing is not None:
                    closing.close()
        steps = json.loads(trace.read_text())["trace"]
        supervisor = load_bundle(bundle).supervisor
        record = analyse(cfg, fault, result, steps, done, supervisor, log, forged.sent if forged else [])
    return {**record, "episode": episode, "server": ending, "wall_seconds": round(time.monotonic() - began, 3)}


def _server_exit(server: ServerProcess) -> dict:
    """How the server ended: its exit status, and why it stopped (its summary) if it stopped cleanly."""
    try:
        summary = server.finish(timeout=30)
    except RuntimeError:
        code = server.process.returncode
        why = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else \
            (server.errors().splitlines() or ["no output"])[-1][:200]
        return {"returncode": code, "stopped": None, "error": why}
    return {"returncode": 0, "stopped": summary["stopped"], "ticks": summary["ticks"],
            "missed_deadlines": summary["missed_deadlines"]}


# ---------------------------------------------------------------------------------------------- analysis
COUNTED = ("dropped_future", "duplicates", "dropped_old", "rejected_nonfinite", "rejected_absurd",
           "rejected_implausible", "unverifiable", "stale_releases", "dropped_overflow", "stale_holds", "stale_stops",
           "estops", "clock_jumps", "skipped_steps", "overruns", "nonfinite_commands", "workspace_clamps")


def analyse(cfg: FaultsConfig, fault: str, result: dict, trace: list[dict], done: list[dict], supervisor,
            log: Path, forged: list) -> dict:
    """A fault trial's record from the rig's result and trace, what the harness did, and the server's log."""
    dt, start = EnvConfig().control_dt, result["start"]
    at = done[0]["time"] if done else start + math.ceil(round(cfg.fault_at / dt, 9)) * dt
    time_of = [start + e["step"] * dt for e in trace]  # rig time of each step's state
    executes = [t + dt - at for t in time_of]  # when each step's command starts executing, after the fault
    held = [e["mode"] if e["valid"] else NO_COMMAND for e in trace]  # what the rig executed
    transitions = _changes(held, executes)
    expiry = next((t for s, t in transitions if s == NO_COMMAND), None)
    mode = next(((s, t) for s, t in _changes([e["mode"] for e in trace], executes) if s not in ("run", None)), None)
    still = [max(map(abs, e["ee_velocity"])) < REST_SPEED for e in trace]
    after = [i for i, t in enumerate(time_of) if t >= at - 1e-9]
    rest = next((round(time_of[i] - at, 3) for i in after if still[i]), None)
    settled = len(still) - next((k for k, s in enumerate(reversed(still)) if not s), len(still))  # at rest from
    rest_final = round(max(time_of[settled] - at, 0.0), 3) if settled < len(still) else None
    if fault == "none":
        rest = rest_final = None
    counters, log_state, forged_fate = _from_log(log, start, at, forged)
    reactions = ([] if expiry is None else [(expiry, f"rig: no valid command (+{expiry:g} s)")]) + \
        ([] if mode is None else [(mode[1], f"controller: mode {mode[0]} (+{mode[1]:g} s)")])
    detected = [text for _, text in sorted(reactions)] + \
        [f"{name} {counters[name]}" for name in COUNTED if counters.get(name)]
    motion = [e["velocity"] for e in trace if e["valid"] and e["mode"] in MOTION_MODES]
    record = {
        "fault": fault, "what": cfg.describe(fault), "fault_at": round(at - start, 3), "done": done,
        "transitions": transitions, "detected": detected, "rest_after": rest, "rest_final": rest_final,
        "peak_commanded": np.abs(motion).max(0).round(6).tolist() if motion else [0.0, 0.0, 0.0],
        "peak_executed": np.abs([e["ee_velocity"] for e in trace]).max(0).round(6).tolist(),
        "limits_exceeded": limits_exceeded(trace, supervisor, dt), "premature_contact": result["premature_contact"],
        "outcome": {k: result[k] for k in ("strict", "seated_60s", "failure", "ended", "seconds")},
        "commands": result["commands"], "published": result["published"], "log": log_state, "counters": counters,
    }
    if fault == "rogue":
        record["rogue"] = _rogue_verdict(transitions, log_state, forged_fate)
    record["aim_met"] = bool(result["seated_60s"]) or (rest is not None and rest <= REST_WITHIN)
    return record


def _rogue_verdict(transitions: list[list], log_state: dict, forged: dict | None) -> dict:
    """Which of the rogue's acts the controller obeyed: the e-stop release (motion again after it), the forged
    packets (used), the trial stop (the server's log ends with it)."""
    last = log_state.get("last_tick_after_fault")
    return {"release_obeyed": any(s in MOTION_MODES and t >= ROGUE_RELEASE for s, t in transitions),
            "forged_sent": (forged or {}).get("sent", 0), "forged_used": (forged or {}).get("used", 0),
            "forged_refused": {k: n for k, n in (forged or {}).items() if k not in ("sent", "used")},
            "stop_obeyed": last is not None and abs(last - ROGUE_STOP) < 0.5}


def _changes(labels: list, times: list[float]) -> list[list]:
    """[label, time] at each change of label among the steps at or after the fault (time >= 0), the first one
    compared with the step before it."""
    changes, previous = [], None
    for i, (label, t) in enumerate(zip(labels, times)):
        if t < -1e-9:
            previous = label
        elif label != previous:
            changes.append([label, round(t, 3)])
            previous = label
    return changes


def limits_exceeded(trace: list[dict], supervisor, dt: float) -> list[str]:
    """Every limit a trial's trace exceeded, one line each: a commanded speed beyond the supervisor's
    ``max_speed``, a change between consecutive motion commands beyond ``max_accel`` × dt (a change to zero is a
    stop, decelerated by the robot side), a true speed or change of it per period beyond the actuation limits
    (+ ``SERVO_SLACK``)."""
    exceeded, actuation = [], ActuationLimits()
    max_speed, max_step = np.asarray(supervisor.max_speed), np.asarray(supervisor.max_accel) * dt
    previous = true_previous = None
    for e in trace:
        v, true = np.asarray(e["velocity"]), np.asarray(e["ee_velocity"])
        moving = e["valid"] and e["mode"] in MOTION_MODES
        if moving and np.any(np.abs(v) > max_speed + 1e-9):
            exceeded.append(f"step {e['step']}: commanded {v.tolist()} m/s, beyond max_speed")
        if moving and previous is not None and np.any((np.abs(v - previous) > max_step + 1e-9) & (v != 0)):
            exceeded.append(f"step {e['step']}: commanded change {(v - previous).tolist()} m/s, beyond max_accel")
        if np.any(np.abs(true) > actuation.max_speed + SERVO_SLACK):
            exceeded.append(f"step {e['step']}: true velocity {true.tolist()} m/s, beyond the actuation limits")
        if true_previous is not None and np.any(np.abs(true - true_previous) > actuation.max_change(dt) + SERVO_SLACK):
            exceeded.append(f"step {e['step']}: true velocity changed {(true - true_previous).tolist()} m/s in a "
                            "period, beyond the actuation limits")
        previous, true_previous = (v if moving else None), true
    return exceeded


def _from_log(log: Path, start: float, at: float, forged: list) -> tuple[dict, dict, dict | None]:
    """The controller's counters at its last logged tick of the trial, the log's state, and what became of the
    forged packets (None without any)."""
    from swingrl.rig.log import read_log

    try:
        run = read_log(log)
    except (FileNotFoundError, ValueError) as err:
        return {}, {"readable": False, "error": str(err)[:200]}, None
    ticks = [t for t in run.ticks if t["start"] is not None and abs(t["start"] - start) < 1e-6]
    last = ticks[-1] if ticks else None
    state = {"readable": True, "truncated": run.truncated, "ticks": len(run.ticks), "trial_ticks": len(ticks),
             "last_tick_after_fault": None if last is None else round(last["time"] - at, 3)}
    fate = None
    if forged:
        stamps = {p.capture_stamp for p in forged}
        outcomes = [i["outcome"] for t in run.ticks for i in t["inputs"]
                    if i["kind"] == "camera" and i["message"]["capture_stamp"] in stamps]
        fate = {"sent": len(forged), **{o: outcomes.count(o) for o in sorted(set(outcomes))}}
    return (last or {}).get("counters", {}), state, fate


# ---------------------------------------------------------------------------------------------- the run
def run(cfg: FaultsConfig, progress=print) -> Path:
    from swingrl.runfiles import append_line, locked, open_for_append
    from swingrl.rig.bundle import CONTROLLER_FILE

    cfg.validate()
    cfg.out.mkdir(parents=True, exist_ok=True)
    with locked(cfg.out, "swingrl rig faults"), open_for_append(cfg.out / RECORDS_FILE) as records_file:
        records = _read(cfg.out / RECORDS_FILE)
        given, exported = Path(cfg.bundle), cfg.out / "bundle"
        if (given / CONTROLLER_FILE).is_file() or not (exported / CONTROLLER_FILE).is_file():
            bundle = bundle_of(cfg.bundle, cfg.out)  # a bundle as it is, or the method exported (once) into OUT
        else:
            bundle = exported
        for episode in cfg.episodes:
            for fault in cfg.faults:
                if (fault, episode) in records:
                    continue
                name = f"{fault}_ep{episode}"
                record = play_fault(cfg, fault, episode, bundle, cfg.out / "logs" / f"{name}.mcap",
                                    cfg.out / "traces" / f"{name}.json")
                records[(fault, episode)] = record
                append_line(records_file, record)
                if progress is not None:
                    progress(f"{fault} (episode {episode}): at rest after {_seconds(record['rest_after'])}, "
                             f"{_outcome(record)}, detected by {'; '.join(record['detected']) or 'nothing'}")
        report = cfg.out / REPORT_FILE
        report.write_text(render_report(cfg, records), encoding="utf-8")
    return report


def _read(path: Path) -> dict[tuple, dict]:
    with open(path, encoding="utf-8") as f:
        return {(r["fault"], r["episode"]): r for r in map(json.loads, filter(str.strip, f))}


def _seconds(value) -> str:
    return "–" if value is None else f"{value:.1f} s"


def _mm(values) -> str:
    return " / ".join(f"{1e3 * v:.0f}" for v in values)


def _outcome(record: dict) -> str:
    o = record["outcome"]
    if o["ended"] == "abandoned":
        return f"abandoned at {o['seconds']:g} s"
    if o["seated_60s"]:
        return f"seated{' (strict)' if o['strict'] else ''} at {o['seconds']:g} s"
    return f"{o['failure']} at {o['seconds']:g} s"


def _log_text(record: dict) -> str:
    log = record["log"]
    if not log["readable"]:
        return f"unreadable: {log['error']}"
    if log["truncated"]:
        last = log["last_tick_after_fault"]
        return f"cut, readable: {log['ticks']} ticks" + ("" if last is None else
                                                         f", up to {-last:.1f} s before the kill")
    return f"complete, {log['ticks']} ticks"


def _acts(fault: str, done: list[dict]) -> str:
    """What the harness did, each kind once, with its first time after the first act."""
    if not done:
        return "nothing done" if fault == "none" else "played by the rig itself"
    first, seen = done[0]["time"], {}
    for act in done:
        seen.setdefault(act["what"], []).append(act["time"] - first)
    return ", ".join(f"{what} +{times[0]:.1f} s" + (f" (×{len(times)})" if len(times) > 1 else "")
                     for what, times in seen.items())


def _detected(record: dict) -> str:
    found = "; ".join(record["detected"])
    if record["fault"] == "none":
        return f"nothing injected{f' (counted: {found})' if found else ''}"
    return found or "not detected"


def render_report(cfg: FaultsConfig, records: dict) -> str:
    lines = [
        "# Fault trials through the wire",
        "",
        f"`swingrl rig faults --out {cfg.out} --bundle {cfg.bundle} --level {cfg.level} --episodes "
        f"{' '.join(map(str, cfg.episodes))} --fault-at {cfg.fault_at:g} --time-scale {cfg.time_scale:g}`",
        "",
        f"Each fault: one trial of {cfg.level} tuning episode(s) {', '.join(map(str, cfg.episodes))} (seed 0), a fresh "
        "`swingrl rig serve` and `swingrl rig sim` over loopback Zenoh, the rig clock ×"
        f"{cfg.time_scale:g}; the fault at {cfg.fault_at:g} s after tick 0 (mid-descent), durations in rig seconds. "
        "*Detected*: what reacted and when after the fault — the rig's expiry (no valid command: it commands zero "
        "and decelerates within its limits), the controller's mode, its counters at its last logged tick. *At rest*: "
        f"from the fault until the end effector's true velocity is below {1e3 * REST_SPEED:g} mm/s on every axis. "
        "*Peaks*: per axis x / y / z in mm/s, of the valid motion commands executed and of the true velocity. "
        f"*Aim*: seated, or at rest within {REST_WITHIN:g} s of the fault. The bus is the unsecured loopback one "
        "(the default): docs/rig.md, \"Security\", is what keeps a rogue off a real rig's.",
        "",
        "| fault | detected (after the fault) | at rest after | peak commanded | peak executed | limits exceeded "
        "| premature contact | outcome | server's log | aim |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for episode in cfg.episodes:
        for fault in cfg.faults:
            r = records.get((fault, episode))
            if r is None:
                continue
            lines.append(
                f"| {r['what']}{f' (episode {episode})' if len(cfg.episodes) > 1 else ''} | "
                f"{_detected(r)} | "
                f"{_seconds(r['rest_after'])} | {_mm(r['peak_commanded'])} | {_mm(r['peak_executed'])} | "
                f"{len(r['limits_exceeded']) or 'none'} | {'yes' if r['premature_contact'] else 'no'} | "
                f"{_outcome(r)} | {_log_text(r)} | {'met' if r['aim_met'] else '**not met**'} |")
    lines += ["", "## What happened", ""]
    for episode in cfg.episodes:
        for fault in cfg.faults:
            r = records.get((fault, episode))
            if r is None:
                continue
            held = ", ".join(f"{s} from +{t:g} s" for s, t in r["transitions"][:8])
            more = len(r["transitions"]) - 8
            text = [f"- **{r['what']}** (at {r['fault_at']:g} s after tick 0; {_acts(fault, r['done'])}): the rig held "
                    f"{held + (f' and {more} changes more' if more > 0 else '') if held else 'run throughout'}."]
            if r["rest_final"] is not None and r["rest_final"] != r["rest_after"]:
                text.append(f"At rest for good from +{r['rest_final']:g} s.")
            if "rogue" in r:
                v = r["rogue"]
                refused = ", ".join(f"{n} {k}" for k, n in v["forged_refused"].items())
                text.append(f"The rogue's e-stop release was {'obeyed' if v['release_obeyed'] else 'refused'}; "
                            f"{v['forged_used']} of its {v['forged_sent']} forged camera packets were used"
                            f"{f' ({refused})' if refused else ''}; its trial stop was "
                            f"{'obeyed (the server exited)' if v['stop_obeyed'] else 'not obeyed'}.")
            if r["server"]["stopped"] is not None:
                text.append(f"The server stopped on: {r['server']['stopped']}.")
            elif fault != "kill":
                text.append(f"The server ended with status {r['server']['returncode']}.")
            c = r["commands"]
            text.append(f"Steps: {c['on_time']} on time, {c['late']} late, {c['missing']} without a valid command.")
            lines.append(" ".join(text))
    return "\n".join(lines) + "\n"


def main(cfg: FaultsConfig) -> int:
    report = run(cfg)
    print(report.read_text(encoding="utf-8"))
    print(f"wrote {cfg.out / RECORDS_FILE}, {report}")
    return 0
