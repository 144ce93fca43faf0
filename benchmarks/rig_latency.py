"""Controller latency on the wire: `swingrl rig serve` in its own process, fed over loopback Zenoh, the other core busy.

    python benchmarks/rig_latency.py [--ticks 10000] [--time-scale 10] [--real-time-ticks 600] [--input-lead-ms 2]
                                     [--bundle DIR] [--no-busy] [--priority 0 [50 …]] [--transport tcp [tls]]
                                     [--tls] [--out FILE]
    python benchmarks/rig_latency.py --quick          # ~20 s smoke run (150 ticks at x10), writes nothing
    python benchmarks/rig_latency.py --profile 2000   # where a tick's time goes: cProfile, in process, no wire
    python benchmarks/rig_latency.py --profile 2000 --gap-ms 8   # … with the process asleep before every tick

The server runs an exported bundle (default: the shipped swingrl policy, exported here) exactly as on a rig. This
process plays the rig: it replays the messages a simulated L5 trial sends at each step (recorded in process with
the same bundle agent, so the controller computes what it would in the closed loop: the wire reproduces the
in-process loop bit for bit, tests/test_rig_wire.py), trial after trial, each step's messages
``--input-lead-ms`` of wall time before the controller's tick, like a rig whose drivers deliver just ahead of the
tick. A busy-loop process keeps the other core busy. ``--priority P …`` repeats the runs with the server's
threads and this feeding process at SCHED_FIFO priority P, as a rig runs its controller and drivers (0: the
normal scheduler, the default). ``--transport tls`` (or ``--tls``) runs the same measurement over mutually
authenticated TLS with access control, on the certificates and configurations of ``swingrl rig secure`` (written
to a temporary folder); ``--transport tcp tls`` runs both, one after the other, in one report. The report goes to
``--out`` (default docs/results/rig_latency.txt). Measured in the server (``swingrl.rig.serve``), wall time, over
the ticks of the trials:

* latency: the newest input's arrival in the server process → the command handed to Zenoh (after ``put``).
  It is the input's wait for the tick (set by the rig: about ``--input-lead-ms``) plus the tick's work;
* work: the tick's wake-up → the command handed to Zenoh (the controller's own share: inbox, estimator, prior,
  residual, supervisor, encode, publish);
* missed deadlines: ticks whose command left after the next tick time, and tick times skipped.

The clock: 10 000 ticks at 10 Hz take 17 minutes, so the default measures them on the rig clock ×10 (a tick
every 10 ms of wall time), then ``--real-time-ticks`` (600: a minute) at the real 10 Hz. Latency and work are wall
times and mean the same at any scale. A deadline at ×10 is 10 ms of wall time, ten times tighter than the rig's
100 ms: every stall that misses a 10 Hz deadline (over 100 ms) misses at ×10 too, but a 10–100 ms stall misses only
at ×10. So the ×10 count bounds the 10 Hz count over the same ticks from above; the real-time run counts misses at
10 Hz itself, over fewer ticks. Target: p99 latency ≤ 5 ms and no missed deadline in 10 000 ticks, with TLS on as
with it off. Ticks whose step's inputs the feeding process delivered after the tick (it was late itself) are
counted and shown apart.

``--profile N`` measures no server: it replays the same recorded trials into a ``RigController`` in this process,
N ticks on the exact step grid, each tick doing what the server's does (decode the step's payloads, as
``Server._drain`` does at the tick; ``RigController.tick``; encode the command), under cProfile, and prints the
tick's time unprofiled, the top functions by their own time, and the cyclic garbage collections that ran inside
ticks (with the bundle's agent and torch loaded, a full collection scans ~200 000 objects: ~0.1 s).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import gc
import io
import json
import math
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swingrl.episodes import TUNING
from swingrl.rig import messages
from swingrl.rig.bundle import load_bundle
from swingrl.rig.config import RigClock
from swingrl.rig.serve import set_priority
from swingrl.rig.simrig import ServerProcess, bundle_of, free_endpoint, trial_messages
from swingrl.rig.secure import write_recipe
from swingrl.rig.transport import Link

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results" / "rig_latency.txt"
TARGET_P99_MS = 5.0
LEVEL = "L5"
START_PERIODS = 3  # each trial's tick 0 is announced this many periods ahead


def shifted(message, offset: float):
    """The message with its stamp moved by ``offset`` s (a recorded trial replayed at another time)."""
    name = "capture_stamp" if isinstance(message, messages.CameraPacket) else "stamp"
    return dataclasses.replace(message, **{name: getattr(message, name) + offset})


def feed(link: Link, clock: RigClock, streams: list[list[list]], ticks: int, dt: float, lead: float) -> list:
    """Replay recorded trials, one after another, until ``ticks`` trial ticks; each trial's (first, last) tick time."""
    windows, done, k = [], 0, 0
    while done < ticks:
        stream = streams[k % len(streams)][: ticks - done]
        k += 1
        start = math.ceil(clock.now() / dt + START_PERIODS) * dt
        link.send(messages.Trial(start, "start"))
        for step, sent in enumerate(stream):
            clock.sleep_until(start + step * dt - lead)
            for message in sent:
                link.send(shifted(message, start))
        last = start + (len(stream) - 1) * dt
        clock.sleep_until(last + 0.5 * dt)  # the tick of the last step has run
        link.send(messages.Trial(clock.now(), "end"))
        windows.append((start, last))
        done += len(stream)
    link.send_until_unsubscribed(messages.Trial(clock.now(), "stop"), timeout=60)
    return windows


def profile_ticks(bundle: Path, streams: list, ticks: int, top: int = 25, gap_ms: float = 0.0) -> list[str]:
    """``--profile``: the replay path in process (module docstring), timed, then under cProfile; the report lines."""
    from swingrl.rig.runtime import RigController
    from swingrl.rig.transport import decode_as

    loaded = load_bundle(bundle)
    controller = RigController(loaded.make_agent, supervisor=loaded.supervisor, runtime=loaded.runtime)
    dt = loaded.runtime.control_dt
    collections_ms: list[tuple[int, float]] = []
    began: dict[str, float] = {}

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            began["t"] = time.perf_counter()
        else:
            collections_ms.append((info["generation"], 1e3 * (time.perf_counter() - began["t"])))

    def trials(n: int) -> list:  # the rig's side, encoded before any timing: (tick 0, [(tick time, payloads)])
        played, done, k, clock = [], 0, 0, 1000.0
        while done < n:
            stream = streams[k % len(streams)][: n - done]
            k, start = k + 1, clock + 1.0
            played.append((start, [(start + step * dt, [(messages.KIND[type(m)], messages.encode(shifted(m, start)))
                                                        for m in sent]) for step, sent in enumerate(stream)]))
            clock, done = start + len(stream) * dt, done + len(stream)
        return played

    def replay(played: list, gap: float = 0.0) -> np.ndarray:
        spent = []
        for start, steps in played:
            controller.start(start)
            for now, payloads in steps:
                if gap:  # asleep until the tick, as the server is between ticks: its caches go cold
                    time.sleep(gap)
                t0 = time.perf_counter()
                for kind, payload in payloads:
                    controller.on_message(decode_as(kind, payload), now - 0.5 * dt)
                messages.encode(controller.tick(now))
                spent.append(time.perf_counter() - t0)
            controller.end()
        return 1e3 * np.array(spent)

    replay(trials(min(ticks, 200)))  # warm-up
    played = trials(ticks)
    gc.callbacks.append(on_gc)
    try:
        plain = replay(played)
        asleep = replay(played, 1e-3 * gap_ms) if gap_ms else None
    finally:
        gc.callbacks.remove(on_gc)
    profiler = cProfile.Profile()
    profiler.enable()
    profiled = replay(played)
    profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    full = [ms for generation, ms in collections_ms if generation == 2]
    lines = [f"{ticks} ticks replayed in process (decode the step's payloads, RigController.tick, encode the command):",
             f"unprofiled p50 {np.percentile(plain, 50):.3f} ms, p99 {np.percentile(plain, 99):.3f} ms, max "
             f"{plain.max():.3f} ms; under cProfile p50 {np.percentile(profiled, 50):.3f} ms",
             *([f"asleep {gap_ms:g} ms before every tick (caches cold, as between the server's ticks): p50 "
                f"{np.percentile(asleep, 50):.3f} ms, p99 {np.percentile(asleep, 99):.3f} ms, max {asleep.max():.3f} ms"]
               if asleep is not None else []),
             f"cyclic GC during those ticks: {len(collections_ms)} collections, {len(full)} of them full (generation "
             "2)" + (f", {max(full):.1f} ms the longest" if full else "")
             + f"; {len(gc.get_objects())} objects tracked",
             "", "cProfile, by own time (the profiled run):", "```"]
    return lines + [line.rstrip() for line in text.getvalue().strip().splitlines() if line.strip()] + ["```"]


def measure(args, bundle: Path, workdir: Path, streams: list, ticks: int, scale: float, priority: int,
            tls: Path | None = None) -> dict:
    """One server run of ``ticks`` trial ticks on a clock ×``scale``, the server and this process at SCHED_FIFO
    ``priority`` (0: normal), over plain TCP or (``tls``: the folder of ``swingrl rig secure``'s files) mTLS:
    per-tick wall times (ms) and the counts."""
    dt = load_bundle(bundle).runtime.control_dt
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    endpoint, epoch, out = free_endpoint("tcp" if tls is None else "tls"), time.monotonic(), workdir / "serve.json"
    clock = RigClock(epoch, scale)
    server = ServerProcess(bundle, endpoint, epoch, scale, out=out, priority=priority,
                           zenoh_config=None if tls is None else tls / "controller.json5")
    try:
        with Link(connect=[endpoint], sends=("proprio", "camera", "camera_alive", "context", "trial"),
                  zenoh_config=None if tls is None else tls / "rig.json5") as link:
            set_priority(priority)  # the feeding rig keeps time as the server does
            for kind in ("trial", "proprio"):
                link.wait_for_receiver(kind, timeout=120)
            windows = feed(link, clock, streams, ticks, dt, args.input_lead_ms * 1e-3 * scale)
        summary = server.finish(timeout=120)
    except BaseException:
        server.kill()
        raise
    finally:
        set_priority(0)
        if busy is not None:
            busy.kill()
            busy.wait()
    timing = {k: np.array([math.nan if v is None else v for v in values])
              for k, values in json.loads(out.read_text())["timing"].items()}
    scheduled = timing["scheduled"]
    in_trial = np.zeros(len(scheduled), dtype=bool)
    for first, last in windows:
        in_trial |= (scheduled >= first - 1e-9) & (scheduled <= last + 1e-9)
    t = {k: v[in_trial] for k, v in timing.items()}
    wall = 1e3 / scale  # wall ms per rig second
    wait = (t["woke"] - t["newest_arrival"]) * wall
    return {
        "summary": summary, "dt": dt, "scale": scale, "priority": priority, "period_ms": dt * wall,
        "transport": "tcp" if tls is None else "tls",
        "trials": len(windows),
        "ticks": int(in_trial.sum()), "latency": (t["published"] - t["newest_arrival"]) * wall, "wait": wait,
        "work": (t["published"] - t["woke"]) * wall, "wake": (t["woke"] - t["scheduled"]) * wall,
        "decode": (t["drained"] - t["woke"]) * wall, "control": (t["computed"] - t["drained"]) * wall,
        "publish": (t["published"] - t["computed"]) * wall,
        # the step's inputs (sent input-lead before the tick) had not come: the newest is the step before's
        "stale": t["scheduled"] - t["newest_arrival"] > 0.5 * dt,
        "late": int(np.sum(t["published"] > t["scheduled"] + dt)), "skipped": summary["skipped"],
        "overruns": sum(trial["counters"]["overruns"] for trial in summary["trials"]), "load": os.getloadavg(),
    }


def section(args, m: dict) -> list[str]:
    s = m["summary"]
    lines = [
        f"{m['ticks']} ticks of {m['trials']} replayed {LEVEL} trials of the {s['method']} bundle (injected loss "
        f"{args.injected_loss:g}), clock x{m['scale']:g} ({m['period_ms']:g} ms wall period), inputs "
        f"{args.input_lead_ms:g} ms before each tick, " + ("a busy loop on the other core" if args.busy else
                                                           "no busy loop") + ", server and feeder scheduled "
        + (f"SCHED_FIFO {m['priority']}" if m["priority"] else "normally") + ", over loopback "
        + ("mTLS with access control (swingrl rig secure)" if m["transport"] == "tls" else "TCP"),
        "",
        "| wall time per tick (ms) | p50 | p99 | max | p99 / target |",
        "|---|---|---|---|---|",
    ]
    on_time = ~m["stale"]
    rows = [("input arrival -> command out (latency)", m["latency"], TARGET_P99_MS),
            ("  ... ticks whose step's inputs came in time", m["latency"][on_time], TARGET_P99_MS),
            ("input arrival -> tick wake-up (the rig's lead)", m["wait"], None),
            ("tick wake-up -> command out (work)", m["work"], TARGET_P99_MS),
            ("  ... decode the queued inputs", m["decode"], None),
            ("  ... the controller (estimator, prior, residual, supervisor)", m["control"], None),
            ("  ... encode and publish the command", m["publish"], None),
            ("tick time -> wake-up (timer)", m["wake"], None)]
    for name, values, target in rows:
        v = values[np.isfinite(values)]
        ratio = f"{np.percentile(v, 99) / target:.2f}" if target else "-"
        lines.append(f"| {name} | {np.percentile(v, 50):.3f} | {np.percentile(v, 99):.3f} | {v.max():.3f} | {ratio} |")
    missed = m["late"] + m["skipped"]
    p99 = np.percentile(m["latency"][np.isfinite(m["latency"])], 99)
    lines += [
        "",
        f"ticks whose step's inputs arrived after the tick (the feeding process was late; the tick used older "
        f"ones): {int(m['stale'].sum())}",
        f"missed {m['period_ms']:g} ms deadlines: {missed} of {m['ticks']} ({m['late']} commands after the next tick "
        f"time, {m['skipped']} tick times skipped); controller overruns (runtime counter): {m['overruns']}",
        f"p99 work / period: {np.percentile(m['work'], 99) / m['period_ms']:.3f}; load average at the end (1, 5, 15 "
        f"min; {os.cpu_count()} cores, the busy loop included): " + ", ".join(f"{x:.1f}" for x in m["load"]),
        f"target p99 latency <= {TARGET_P99_MS:g} ms: {'met' if p99 <= TARGET_P99_MS else 'MISSED'} ({p99:.2f} ms); "
        f"no missed deadline: {'met' if missed == 0 else 'MISSED'} ({missed})",
    ]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ticks", type=int, default=10_000, help="trial ticks on the accelerated clock")
    parser.add_argument("--time-scale", type=float, default=10.0, help="rig seconds per wall second (1: real time)")
    parser.add_argument("--real-time-ticks", type=int, default=600, help="then trial ticks at the real 10 Hz (0: none)")
    parser.add_argument("--input-lead-ms", type=float, default=2.0, help="wall ms between a step's inputs and its tick")
    parser.add_argument("--episodes", type=int, default=8, help="L5 tuning episodes recorded and replayed in turn")
    parser.add_argument("--injected-loss", type=float, default=0.0, help="L5 injected camera loss of those trials")
    parser.add_argument("--bundle", type=Path, default=None, help="bundle or learned method (default: swingrl)")
    parser.add_argument("--no-busy", dest="busy", action="store_false", help="leave the other core idle")
    parser.add_argument("--priority", type=int, nargs="+", default=[0],
                        help="SCHED_FIFO priorities of the server and the feeder, one run each (0: normal)")
    parser.add_argument("--transport", nargs="+", choices=("tcp", "tls"), default=["tcp"],
                        help="plain TCP and/or mTLS with access control (swingrl rig secure), one run each")
    parser.add_argument("--tls", action="store_true", help="the same as --transport tls")
    parser.add_argument("--out", type=Path, default=None, help=f"write the report here (default: {RESULTS}, "
                        "except with --quick)")
    parser.add_argument("--quick", action="store_true", help="a small configuration (~20 s), to check the script")
    parser.add_argument("--gap-ms", type=float, default=0.0,
                        help="--profile: also time the ticks with the process asleep this long before each one")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="instead: profile N ticks of the replay path in process (no server, no wire)")
    args = parser.parse_args()
    if args.quick:
        args.ticks, args.real_time_ticks, args.episodes = min(args.ticks, 150), 0, 1
    if args.tls:
        args.transport = ["tls"]
    if args.ticks < 1 or args.real_time_ticks < 0 or args.episodes < 1 or not args.time_scale > 0:
        parser.error("--ticks and --episodes must be >= 1, --real-time-ticks >= 0 and --time-scale > 0")
    lines = [f"`python benchmarks/rig_latency.py{''.join(' ' + a for a in sys.argv[1:])}`"]
    with tempfile.TemporaryDirectory() as tmp:
        bundle = bundle_of(args.bundle or "swingrl", Path(tmp))
        make_agent = load_bundle(bundle).make_agent
        streams = [trial_messages(make_agent(), LEVEL, episode, injected_loss=args.injected_loss)
                   for episode in TUNING.indices(args.episodes)]
        if args.profile:
            print("\n".join(lines + ["", *profile_ticks(bundle, streams, args.profile, gap_ms=args.gap_ms)]))
            return 0
        runs = [(args.ticks, args.time_scale)] + ([(args.real_time_ticks, 1.0)] if args.real_time_ticks else [])
        tls = write_recipe(Path(tmp) / "tls")["ca.pem"].parent if "tls" in args.transport else None
        for transport in dict.fromkeys(args.transport):
            for priority in args.priority:
                for ticks, scale in runs:
                    m = measure(args, bundle, Path(tmp), streams, ticks, scale, priority,
                                tls if transport == "tls" else None)
                    lines += ["", *section(args, m)]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    out = args.out or (None if args.quick else RESULTS)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
