"""`swingrl rig serve`: the exported controller as its own process, on the wire.

The server loads a bundle (:func:`swingrl.rig.bundle.load_bundle`), subscribes to the rig's inputs
(``swingrl/<rig>/proprio|camera|context|estop|trial``, :mod:`swingrl.rig.transport`) and publishes one
``Command`` per tick on ``swingrl/<rig>/command``. An input is decoded on the transport's thread and handed to
``RigController.on_message(message, arrival)`` there (it only queues; ``arrival`` is the rig time the payload
reached this process); trial messages and signals go to the main thread, which sleeps until each tick time,
ticks the controller and publishes the command.

Ticks are at rig times S + k·dt (dt: the bundle's ``RuntimeConfig.control_dt``, 10 Hz): S is the first multiple
of dt after the server starts. The server ticks and publishes a command on every tick in every state — idle
before the first trial and between trials, waiting, e-stopped, in fault — each with its mode and its expiry
(``Command.valid_until``), so a watchdog on the robot side sees a live controller, and shutdown publishes a final
zero. A rig's ``Trial(start)`` stamped within ``START_TOLERANCE`` of this clock moves the grid to the trial's tick
0 (idle ticks go on until then) and restarts the controller there (a fresh agent); one stamped farther away is
refused in one line and the server ticks on. A tick that wakes so late that the next tick time has passed is not
made up with a burst: the missed times are skipped (counted), and the controller is ticked once with the real
time, which it handles. ``Trial(end)`` idles the controller until the next start; ``Trial(stop)``, ``--ticks N``,
SIGTERM or SIGINT shut it down cleanly (the log and the session closed, a summary printed as one JSON line). A
payload that does not decode is counted and reported in one line on stderr, and the server goes on.

Every tick's timing is kept on the rig clock and reported in wall seconds (÷ the time scale): *latency* is from the
newest input's arrival in this process to the command having been handed to the transport, *work* from the
tick's wake-up to the same point, *wake* from the tick time to the wake-up. A tick misses its deadline when its
command leaves after the next tick time, or when it is skipped (``benchmarks/rig_latency.py``).
"""

from __future__ import annotations

import collections
import gc
import json
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np

from swingrl.options import MaybeFloat, MaybeInt, MaybePath, shown_default
from swingrl.rig import messages
from swingrl.rig.config import RigClock
from swingrl.rig.supervisor import ZERO_MODES
from swingrl.rig.transport import DEFAULT_ENDPOINT, DEFAULT_RIG, RIG_INPUTS, Link, decode_as, session_config
from swingrl.runfiles import jsonable

RAW_LIMITS = {"proprio": 64, "camera": 64, "camera_alive": 16, "context": 16}  # payloads queued undecoded between two ticks
MALFORMED_LINES = 20  # malformed payloads reported one line each; after these, every 1000th
IDLE_WAIT = 0.5  # s wall: the longest the loop blocks before looking at the clock again
START_TOLERANCE = 2.0  # s rig time: a trial start stamped farther from this clock is refused (the sides keep other
# clocks, or the message is forged or replayed); the server keeps ticking


@dataclass(frozen=True)
class ServeConfig:
    bundle: Path = Path("bundles/swingrl")
    """The exported controller (`swingrl export --out DIR`)."""
    trust: MaybePath = None
    """Run the bundle only if it is signed by this Ed25519 public key in PEM (`swingrl rig keygen`, `swingrl export
    --sign`) over exactly its current files."""
    rig: str = DEFAULT_RIG
    """Rig name: messages travel under swingrl/<rig>/…"""
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Zenoh endpoints to listen on (the rig connects to one)."""
    connect: Annotated[tuple[str, ...], shown_default("none")] = ()
    """Zenoh endpoints to connect to (when the rig listens instead)."""
    epoch: MaybeFloat = None
    """The rig clock's epoch, a time.monotonic() reading both processes are given (default: now)."""
    time_scale: float = 1.0
    """Rig seconds per wall second (the rig must be given the same)."""
    log: MaybePath = None
    """Write every tick to this MCAP log (swingrl.rig.log; `swingrl rig replay` reads it)."""
    ticks: MaybeInt = None
    """Stop after this many ticks (default: run until a stop message, SIGTERM or SIGINT)."""
    out: MaybePath = None
    """Also write the summary, with every tick's timing, to this JSON file."""
    priority: int = 0
    """Real-time priority (SCHED_FIFO, 1-99) of every thread of the server (the tick loop, the transport's), as a
    rig runs its controller; 0: the normal scheduler. Needs CAP_SYS_NICE (root)."""
    zenoh_config: MaybePath = None
    """A Zenoh JSON5 config (TLS, access control: `swingrl rig secure`); --listen and --connect override its own."""
    insecure: bool = False
    """Allow an endpoint off loopback without TLS (anyone who reaches it is obeyed)."""


class Server:
    """The tick loop around one ``RigController`` (module docstring)."""

    def __init__(self, controller, clock: RigClock, control_dt: float):
        self.controller, self.clock, self.dt = controller, clock, control_dt
        self.counters = {"ticks": 0, "skipped": 0, "late": 0, "malformed": 0, "refused_starts": 0,
                         "expired_commands": 0}
        self.trials: list[dict] = []  # per trial: the controller's counters and status at its end
        self.timing: dict[str, list[float]] = {"scheduled": [], "woke": [], "newest_arrival": [], "drained": [],
                                               "computed": [], "published": []}
        self.next_tick: float | None = None  # the rig time of the next tick
        self._pending_start: float | None = None  # a trial start received, due at this rig time
        self._control: queue.SimpleQueue = queue.SimpleQueue()  # (trial message, arrival) and stop requests
        self._raw = {kind: collections.deque() for kind in RAW_LIMITS}  # kind -> (arrival, payload), undecoded
        self._raw_overflow = 0
        self._lock = threading.Lock()
        self._newest_arrival = math.nan  # rig time; NaN until the first input
        self._stop_reason: str | None = None

    # -------------------------------------------------------------- the transport's threads
    def on_payload(self, kind: str, payload: bytes, arrival: float) -> None:
        """A payload from the transport. Trial messages and e-stops are decoded at once (an e-stop is never
        dropped); the others wait undecoded in a bounded queue per kind (the oldest dropped when it is full) and
        are decoded on the control thread at the next tick, so a flood costs this thread next to nothing."""
        if kind in RAW_LIMITS:
            with self._lock:
                queue_ = self._raw[kind]
                if len(queue_) >= RAW_LIMITS[kind]:
                    queue_.popleft()
                    self._raw_overflow += 1
                queue_.append((arrival, payload))
                if math.isnan(self._newest_arrival) or arrival > self._newest_arrival:
                    self._newest_arrival = arrival
            return
        self._deliver(kind, payload, arrival)

    def _deliver(self, kind: str, payload: bytes, arrival: float) -> None:
        try:
            message = decode_as(kind, payload)
            if isinstance(message, messages.Trial) and not messages.finite(message):
                raise messages.MessageError(f"trial {message.event} at a non-finite time {message.stamp}")
        except messages.MessageError as err:
            with self._lock:
                self.counters["malformed"] += 1
                count = self.counters["malformed"]
            if count <= MALFORMED_LINES or count % 1000 == 0:  # a flood of garbage must not flood the log too
                print(f"swingrl rig serve: malformed {kind} payload ignored ({count} so far): {err}", file=sys.stderr,
                      flush=True)
            return
        if isinstance(message, messages.Trial):
            self._control.put((message, arrival))
            return
        with self._lock:
            if math.isnan(self._newest_arrival) or arrival > self._newest_arrival:
                self._newest_arrival = arrival
        self.controller.on_message(message, arrival)

    def _drain(self) -> None:
        """Decode what the transport queued (control thread) and hand it to the controller in arrival order."""
        with self._lock:
            queued = sorted((arrival, kind, payload)
                            for kind, queue_ in self._raw.items() for arrival, payload in queue_)
            for queue_ in self._raw.values():
                queue_.clear()
            overflow, self._raw_overflow = self._raw_overflow, 0
        if overflow:
            self.controller.count_dropped(overflow)
        for arrival, kind, payload in queued:
            self._deliver(kind, payload, arrival)

    def request_stop(self, reason: str) -> None:
        """Stop at the next turn of the loop (safe in a signal handler: SimpleQueue.put is reentrant)."""
        self._control.put(reason)

    # -------------------------------------------------------------- the main thread
    def run(self, link: Link, ticks: int | None = None) -> str:
        """Tick until a stop (message, signal) or ``ticks`` ticks; returns why it stopped. Every tick publishes a
        command, idle or not, and the last thing sent is a zero command."""
        self.next_tick = math.floor(self.clock.now() / self.dt + 1.0) * self.dt
        while self._stop_reason is None:
            wait = (self.next_tick - self.clock.now()) / self.clock.scale
            if wait > 0:
                try:
                    self._handle(self._control.get(timeout=min(wait, IDLE_WAIT)))
                except queue.Empty:
                    pass
                continue
            if self._pending_start is not None and self.next_tick >= self._pending_start - 1e-9:
                self._begin_trial(self._pending_start)
            self._tick(link, self.next_tick)
            if ticks is not None and self.counters["ticks"] >= ticks:
                self._stop_reason = f"{ticks} ticks"
        self._end_trial()
        link.send(self.controller.tick(self.clock.now()))  # idle now: a final zero command
        return self._stop_reason

    def _handle(self, item) -> None:
        if isinstance(item, str):
            self._stop_reason = item
            return
        item, arrival = item if isinstance(item, tuple) else (item, self.clock.now())
        if item.event == "start":
            now = self.clock.now()
            if abs(item.stamp - now) > START_TOLERANCE:
                self.counters["refused_starts"] += 1
                print(f"swingrl rig serve: refused a trial start at rig time {item.stamp:.3f} s: this clock reads "
                      f"{now:.3f} s, more than {START_TOLERANCE:g} s away (give both sides the same --epoch and "
                      "--time-scale)", file=sys.stderr, flush=True)
                return
            self._pending_start = item.stamp
            self._drain()
            self.controller.announce(now, since=arrival)  # what arrived before the start message is not the trial's
            if item.stamp <= now:
                self.next_tick = now  # tick 0 is due: the controller steps the time that has passed
            else:  # tick on, on the start's grid, until tick 0
                self.next_tick = item.stamp - math.floor((item.stamp - now) / self.dt) * self.dt
        elif item.event == "end":
            self._pending_start = None
            self._end_trial()  # a repeated end changes nothing
        else:
            self._stop_reason = "stop message"

    def _begin_trial(self, start: float) -> None:
        self._end_trial()  # a new trial without an end: the last one still counts
        self._pending_start = None
        self.controller.start(start)

    def _end_trial(self) -> None:
        if self.controller.idle:
            return
        if self.controller.status()["started"]:
            self.trials.append({"counters": dict(self.controller.counters),
                                "status": jsonable(self.controller.status())})
        self.controller.end()

    def _tick(self, link: Link, scheduled: float) -> None:
        with self._lock:
            newest = self._newest_arrival
        woke = self.clock.now()
        self._drain()
        drained = self.clock.now()
        command = self.controller.tick(woke)
        now = self.clock.now()
        if now >= command.valid_until:  # the tick outlasted its command's lifetime: never publish an expired one,
            self.counters["expired_commands"] += 1  # but a fresh zero, so the rig still holds a valid command
            mode = command.mode if command.mode in ZERO_MODES else "stop"
            command = messages.Command(now, command.tick, (0.0, 0.0, 0.0), mode,
                                       now + (command.valid_until - command.stamp))
            self.controller.supersede(command)  # the rig executes zero: the next command's ramp starts there
        link.send(command)
        published = self.clock.now()
        for name, value in zip(self.timing, (scheduled, woke, newest, drained, now, published)):
            self.timing[name].append(value)
        self.counters["ticks"] += 1
        following = scheduled + self.dt
        if published > following:
            self.counters["late"] += 1
        missed = max(math.floor((self.clock.now() - following) / self.dt) + 1, 0)  # tick times already past
        self.counters["skipped"] += missed
        self.next_tick = following + missed * self.dt

    # -------------------------------------------------------------- report
    def summary(self) -> dict:
        t = {k: np.asarray(v, dtype=float) for k, v in self.timing.items()}
        scale = self.clock.scale
        fed = np.isfinite(t["newest_arrival"])
        return {
            **self.counters, "missed_deadlines": self.counters["late"] + self.counters["skipped"],
            "latency_ms": _stats((t["published"] - t["newest_arrival"])[fed] / scale),
            "work_ms": _stats((t["published"] - t["woke"]) / scale),
            "wake_ms": _stats((t["woke"] - t["scheduled"]) / scale),
            "time_scale": scale, "control_dt": self.dt, "trials": self.trials,
        }


def set_priority(priority: int) -> None:
    """Every thread of this process at SCHED_FIFO ``priority`` (threads started later inherit it), or back on
    the normal scheduler for 0. Without CAP_SYS_NICE: a ValueError."""
    policy = os.SCHED_FIFO if priority else os.SCHED_OTHER
    try:
        for thread in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(thread), policy, os.sched_param(priority))
    except PermissionError:
        raise ValueError("--priority needs CAP_SYS_NICE (run as root, or give 0)") from None


def _stats(seconds: np.ndarray) -> dict:
    if not len(seconds):
        return {"count": 0}
    ms = 1e3 * seconds
    return {"count": len(ms), "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


def main(cfg: ServeConfig) -> int:
    from swingrl.rig.bundle import load_bundle
    from swingrl.rig.log import TickLog
    from swingrl.rig.runtime import RigController

    session_config(cfg.listen, cfg.connect, cfg.zenoh_config, cfg.insecure)  # a bad one: one line, before loading
    if cfg.ticks is not None and cfg.ticks < 1:
        raise ValueError(f"--ticks must be >= 1, got {cfg.ticks}")
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    if not 0 <= cfg.priority <= top:
        raise ValueError(f"--priority must lie in 0 … {top} (0: the normal scheduler), got {cfg.priority}")
    for path in (cfg.log, cfg.out):
        if path is not None and not path.parent.is_dir():
            raise ValueError(f"{path}: no folder {path.parent}")
    bundle = load_bundle(cfg.bundle, trust=cfg.trust)
    print(f"swingrl rig serve: bundle {cfg.bundle} SHA-256 {bundle.digest_summary()}", file=sys.stderr, flush=True)
    clock = RigClock(time.monotonic() if cfg.epoch is None else cfg.epoch, cfg.time_scale)
    log = (TickLog(cfg.log, agent={"bundle": str(cfg.bundle.resolve())}, bundle_sha256=bundle.digests)
           if cfg.log is not None else None)
    try:
        controller = RigController(bundle.make_agent, supervisor=bundle.supervisor, runtime=bundle.runtime, log=log,
                                   clock_scale=clock.scale)
        gc.collect()  # the agent, ONNX Runtime and the imports made ~10^5 objects: a full collection of them
        gc.freeze()  # inside a tick stalls it by up to 0.1 s, so they are moved out of the collector's reach
        server = Server(controller, clock, bundle.runtime.control_dt)
        for signum in (signal.SIGTERM, signal.SIGINT):
            signal.signal(signum, lambda num, _frame: server.request_stop(signal.Signals(num).name))
        with Link(cfg.rig, listen=cfg.listen, connect=cfg.connect, sends=("command",), receives=RIG_INPUTS,
                  on_payload=server.on_payload, clock=clock.now, zenoh_config=cfg.zenoh_config,
                  insecure=cfg.insecure) as link:
            if cfg.priority:
                set_priority(cfg.priority)  # the session's threads too, and the ones it starts later
            print(f"swingrl rig serve: {bundle.method} on {', '.join(cfg.listen + cfg.connect)} (rig {cfg.rig}), "
                  f"rig clock epoch {clock.epoch!r} ×{clock.scale:g}: give the rig the same --epoch and --time-scale",
                  file=sys.stderr, flush=True)
            reason = server.run(link, cfg.ticks)
    finally:
        if log is not None:
            log.close()
    summary = {"stopped": reason, "method": bundle.method, **server.summary()}
    print(json.dumps(summary), flush=True)
    if cfg.out is not None:
        timing = {k: [None if math.isnan(v) else v for v in values] for k, values in server.timing.items()}
        cfg.out.write_text(json.dumps({**summary, "timing": timing}) + "\n")
    return 0
