"""The controller and the simulated rig as separate processes over loopback Zenoh (swingrl.rig.transport, serve,
simrig), and the pieces they are made of: keys and endpoints, the trial message, the serve loop's timing rules,
the 60 s trial episode and its judgement, the `swingrl rig` commands.

The end-to-end test plays two trials through one server on a ×5 clock and checks what the design guarantees:
every step whose timing both sides kept executes the command of the tick before it, computed from the env's own
observation, so the commands equal, bit for bit, those of the same bundle agent stepping the same episode in
process (up to the first step a loaded machine disturbed; with none, the outcome is the same too); the controller's
counters add up with what the rig sent; a malformed payload is counted, not fatal; the log replays.
"""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import threading
import time
import warnings

import numpy as np
import pytest

from swingrl.cli import main as cli
from swingrl.episodes import TUNING
from swingrl.rig import messages
from swingrl.rig.config import RigClock
from swingrl.rig.serve import Server
from swingrl.rig.simrig import (ServerProcess, free_endpoint, judge, play_in_process, rig_level, run_sim,
                                trial_scenario, trial_steps)
from swingrl.rig.transport import Link, decode_as, key, session_config
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.config import EnvConfig

SCALE = 5.0  # the end-to-end clock: ×5, a 20 ms wall period


# ---------------------------------------------------------------------------------------------- wire pieces
def test_keys_are_one_chunk_per_rig_and_kind():
    assert key("sim", "proprio") == "swingrl/sim/proprio"
    for bad in ("", "a/b", "rig*", "$x"):
        with pytest.raises(ValueError, match="rig name"):
            key(bad, "proprio")
    with pytest.raises(ValueError, match="unknown message kind"):
        key("sim", "telemetry")


def test_a_session_needs_an_endpoint_and_refuses_a_bad_one():
    with pytest.raises(ValueError, match="--listen or --connect"):
        session_config()
    with pytest.raises(ValueError, match="cannot open the Zenoh session"):
        Link(listen=["tcp/127.0.0.1:99999"])


def test_a_payload_of_another_kind_on_a_key_is_malformed():
    payload = messages.encode(messages.Trial(1.0, "start"))
    assert decode_as("trial", payload) == messages.Trial(1.0, "start")
    with pytest.raises(messages.MessageError, match="a trial message on the camera key"):
        decode_as("camera", payload)
    with pytest.raises(messages.MessageError, match="trial.event"):
        messages.decode(payload.replace(b'"start"', b'"pause"'))


def test_two_links_talk_over_loopback_and_only_there():
    endpoint, got = free_endpoint(), queue.SimpleQueue()
    with Link("wiretest", listen=[endpoint], receives=["proprio"], on_payload=lambda *a: got.put(a)), \
            Link("wiretest", connect=[endpoint], sends=["proprio"]) as rig:
        rig.wait_for_receiver("proprio", timeout=10)
        sent = messages.Proprio(1.5, (0.1, -0.2, 0.8), (0.0, 0.01, -0.02))
        rig.send(sent)
        kind, payload, arrival = got.get(timeout=5)
    assert kind == "proprio" and messages.decode(payload) == sent and math.isfinite(arrival)


# ---------------------------------------------------------------------------------------------- the serve loop
class _Counting:
    """A stand-in controller: records each tick's time; one tick can be made to take ``slow`` wall seconds."""

    counters = {"ticks": 0}

    def __init__(self, slow_tick: int | None = None, slow: float = 0.0):
        self.starts, self.ticks, self.slow_tick, self.slow, self.inputs = [], [], slow_tick, slow, []
        self.idle = True

    def start(self, now):
        self.starts.append(now)
        self.idle = False

    def end(self):
        self.idle = True

    def announce(self, now, since=math.inf):
        pass

    def count_dropped(self, inputs):
        pass

    def supersede(self, command):
        self.superseded = command

    def on_message(self, message, arrival):
        self.inputs.append((message, arrival))

    def tick(self, now):
        self.ticks.append(now)
        if len(self.ticks) == self.slow_tick:
            time.sleep(self.slow)
        return messages.Command(now, len(self.ticks), (0.0, 0.0, 0.0), "run", now + 0.3)

    def status(self):
        return {"started": True}


class _Sent:
    def __init__(self):
        self.commands = []

    def send(self, message):
        self.commands.append(message)


def test_serve_ticks_on_the_grid_and_skips_what_a_slow_tick_missed_without_a_burst():
    dt, scale = 0.1, 5.0  # 20 ms wall periods
    controller = _Counting(slow_tick=3, slow=2.5 * dt / scale)  # the third tick ends half-way through step 4
    server = Server(controller, RigClock(time.monotonic(), scale), dt)
    server.run(_Sent(), ticks=8)
    times = np.array(controller.ticks[:-1])  # the last: the final zero command at shutdown
    grid = np.round(times / dt)  # an idle server ticks on the multiples of dt
    assert list(grid - grid[0]) == [0, 1, 2, 5, 6, 7, 8, 9]  # 3 and 4 skipped, not made up; then on the grid again
    assert server.counters["skipped"] == 2 and server.counters["late"] == 1
    assert server.summary()["missed_deadlines"] == 3
    assert np.all(times - grid * dt >= -1e-9)  # never early


def test_a_tick_that_outlasts_its_commands_lifetime_publishes_a_fresh_zero_not_an_expired_command():
    dt, scale = 0.1, 5.0
    controller = _Counting(slow_tick=3, slow=0.4 / scale)  # 0.4 rig s: past the command's 0.3 s lifetime
    server = Server(controller, RigClock(time.monotonic(), scale), dt)
    sent = []

    class _Timed:
        def send(self, message):
            sent.append((server.clock.now(), message))

    server.run(_Timed(), ticks=5)
    assert all(command.valid_until > at for at, command in sent)  # nothing already expired when it left
    at, third = sent[2]
    assert third.tick == 3 and third.velocity == (0.0, 0.0, 0.0) and third.mode == "stop"
    assert third.valid_until - third.stamp == pytest.approx(0.3) and server.counters["expired_commands"] == 1
    assert [c.mode for _, c in sent[:2] + sent[3:5]] == ["run"] * 4


def test_serve_counts_a_malformed_payload_in_one_line_and_restarts_on_a_trial(capsys):
    controller = _Counting()
    server = Server(controller, RigClock(time.monotonic(), 20.0), 0.1)
    server.on_payload("camera", b"{not json", 1.0)
    server.on_payload("proprio", messages.encode(messages.EStop(1.0, True)), 1.0)
    server.on_payload("trial", messages.encode(messages.Trial(math.nan, "start")), 1.0)
    server._drain()  # rig inputs are decoded on the control thread, at the next tick
    err = capsys.readouterr().err.strip().splitlines()
    assert server.counters["malformed"] == 3 and len(err) == 3 and any("malformed camera payload" in e for e in err)
    server.on_payload("proprio", messages.encode(messages.Proprio(2.0, (0, 0, 1), (0, 0, 0))), 2.5)
    assert controller.inputs == []  # queued undecoded …
    server._drain()
    assert [a for _, a in controller.inputs] == [2.5]  # … and handed over in the tick
    start = server.clock.now() + 0.5
    server.on_payload("trial", messages.encode(messages.Trial(start, "start")), 3.0)
    stop = messages.encode(messages.Trial(start + 1.0, "stop"))
    threading.Timer(0.1, server.on_payload, ("trial", stop, 3.1)).start()
    sent = _Sent()
    assert server.run(sent) == "stop message"  # 2 rig s at ×20: the trial started at its stamp, on its grid
    assert controller.starts == [start] and controller.idle and len(sent.commands) == len(controller.ticks)


def test_serve_counts_hostile_payloads_without_raising_and_without_flooding_its_log(capsys):
    from swingrl.rig.serve import MALFORMED_LINES

    server = Server(_Counting(), RigClock(time.monotonic(), 20.0), 0.1)
    hostile = [b'{"kind": {"a": 1}, "version": 2}', b'{"kind": "estop", "version": 2, "stamp": 1' + b"0" * 400 +
               b', "engaged": false}', b"[" * 100000, b"\x00" * 10, b'{"kind": "estop", "version": 1, "stamp": 1.0, '
               b'"engaged": false}']
    for k in range(3000):
        server.on_payload("estop", hostile[k % len(hostile)], 1.0)
    lines = capsys.readouterr().err.strip().splitlines()
    assert server.counters["malformed"] == 3000 and len(lines) == MALFORMED_LINES + 3
    assert all(len(line) < 400 for line in lines)


def test_a_flood_on_the_wire_is_queued_undecoded_and_bounded_before_the_controller():
    """20 000 camera payloads between two ticks: the transport's thread only queues them (bounded, the oldest
    dropped), the tick decodes what is kept, and the controller counts every drop."""
    from swingrl.agents.methods import make_agent
    from swingrl.rig.runtime import RigController
    from swingrl.rig.serve import RAW_LIMITS

    controller = RigController(lambda: make_agent("prior", "L5"))
    server = Server(controller, RigClock(time.monotonic(), 20.0), 0.1)
    controller.start(1.0)
    packet = messages.encode(messages.CameraPacket(0.9, (0.0, 0.0), (0.0, 0.0), 0.2, 0.0, (0.0, 0.0), 0.0, 0.0))
    for _ in range(20000):
        server.on_payload("camera", packet, 0.95)
    server.on_payload("estop", messages.encode(messages.EStop(0.95, True)), 0.95)
    server._drain()
    command = controller.tick(1.0)
    assert command.mode == "estop" and len(controller._last_record["inputs"]) == RAW_LIMITS["camera"] + 1
    assert controller.counters["dropped_overflow"] == 20000 - RAW_LIMITS["camera"]


# ---------------------------------------------------------------------------------------------- the trial episode
def test_the_60_s_trial_is_the_benchmark_episode_for_the_benchmark_horizon():
    level, episode, config = rig_level("L5", injected_loss=0.3), TUNING.start + 3, EnvConfig()
    bench = scenario_lib.sample(level, episode)
    trial = trial_scenario(level, episode)
    n = config.episode_steps + 1
    assert trial.wind_xy.shape[0] == trial_steps(config.control_dt) + 1 == 601
    assert bench.physical == trial.physical and bench.start == trial.start
    for got, want in ((trial.wind_xy, bench.wind_xy), (trial.channel_draws.noise, bench.channel_draws.noise),
                      (trial.channel_draws.capture, bench.channel_draws.capture)):
        assert np.array_equal(got[:n], want)
    assert np.abs(trial.channel_draws.noise[n:]).max() > 0  # the trial goes on sensing after 30 s


def test_judge_is_strict_within_the_benchmark_horizon_and_seated_within_60_s():
    seated = {"success_strict": True, "success_broad": True, "failure": None}
    assert judge(seated, 120) | {"seconds": 0} == {"strict": True, "benchmark_failure": None, "seated_60s": True,
                                                    "failure": None, "steps": 120, "seconds": 0}
    late = judge(seated, 420)
    assert not late["strict"] and late["benchmark_failure"] == "timeout" and late["seated_60s"]
    assert not judge({"success_strict": False, "success_broad": False, "failure": "tilt"}, 80)["seated_60s"]


# ---------------------------------------------------------------------------------------------- the commands
def test_rig_group_lists_its_commands_and_refuses_bad_ones(capsys):
    assert cli(["rig"]) == 0
    listed = capsys.readouterr().out
    assert "rig serve" in listed and "rig sim" in listed and "rig replay" in listed
    assert cli(["--help"]) == 0 and "rig serve" in capsys.readouterr().out
    assert cli(["rig", "bogus"]) == 2 and "unknown command 'rig bogus'" in capsys.readouterr().err
    assert cli(["rig", "sim", "--level", "L4", "--injected-loss", "0.3"]) == 2
    assert "L5 only" in capsys.readouterr().err
    assert cli(["rig", "sim", "--lead", "1.5"]) == 2 and "--lead" in capsys.readouterr().err
    assert cli(["rig", "sim", "--episode", "-1"]) == 2 and "--episode must be" in capsys.readouterr().err
    assert cli(["rig", "sim", "--connect", "bogus"]) == 2
    assert "Endpoints must be of the form" in capsys.readouterr().err
    assert cli(["rig", "serve", "--priority", "100"]) == 2 and "--priority must lie in" in capsys.readouterr().err
    assert cli(["rig", "serve", "--bundle", "/nonexistent/bundle"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_rig_sim_without_a_controller_says_so_in_one_line(capsys):
    assert cli(["rig", "sim", "--connect", free_endpoint(), "--wait", "0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is `swingrl rig serve` running" in err[0]


# ---------------------------------------------------------------------------------------------- two processes
@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    from swingrl.rig.bundle import export

    return export("swingrl", tmp_path_factory.mktemp("bundle") / "swingrl")


def test_serve_shuts_down_cleanly_on_sigterm_with_its_log_closed(bundle, tmp_path):
    from swingrl.rig.log import read_log

    endpoint, log = free_endpoint(), tmp_path / "idle.mcap"
    server = ServerProcess(bundle, endpoint, time.monotonic(), SCALE, log_path=log)
    try:
        with Link(connect=[endpoint], sends=["proprio"]) as rig:
            rig.wait_for_receiver("proprio", timeout=60)
        time.sleep(0.2)
        os.kill(server.process.pid, signal.SIGTERM)
        summary = server.finish(timeout=30)
    finally:
        server.kill()
    assert summary["stopped"] == "SIGTERM" and summary["ticks"] > 0
    ticks = read_log(log).ticks
    assert len(ticks) == summary["ticks"] + 1  # every tick and the final zero command logged, the file finished
    assert ticks[-1]["command"] == [0.0, 0.0, 0.0] and ticks[-1]["mode"] == "idle"


def first_disturbed_step(trace: list[dict], ticks: list[dict], dt: float, ages: list[int] | None = None) -> int | None:
    """The first step the wire disturbed, or None. A step is kept when the rig executed the command of that step's
    own tick, and that tick ran once, on time, on exactly the step's measurements, all of which had arrived by the
    step's time: the proprioception *and the context* stamped at the step (the context carries the wind, which
    changes every step; the rig's streams travel on separate keys, whose callbacks run on separate threads, so the
    step's context can reach the controller after its proprioception, or be lost, and the tick then uses the
    previous step's wind), and (given the in-process ``ages``) the camera packet the env delivered at the step,
    seen at the env's observation age. An input that arrived after its step's time means the rig (or the wire)
    did not keep time, even where the tick, late too, still used it."""
    records: dict[int, list[dict]] = {}
    for record in ticks:
        records.setdefault(record["tick"], []).append(record)
    for entry in trace:
        step = entry["step"]
        logged = records.get(step, [])
        if entry["tick"] != step or len(logged) != 1:
            return step
        record = logged[0]
        due = record["start"] + step * dt
        if (record["skipped_steps"] or record["early"] or record["proprio_age"] is None
                or record["proprio_age"] >= 0.5 * dt):
            return step
        wanted = {("proprio", step), ("context", step)}
        if ages is not None:
            if record["observation_age"] != ages[step]:
                return step
            if step == 0 or ages[step] != ages[step - 1] + 1:  # a new packet was delivered at this step
                wanted.add(("camera", step - ages[step]))
        arrived = {}
        for i in record["inputs"]:
            if i["outcome"] == "used":
                stamp = i["message"]["capture_stamp" if i["kind"] == "camera" else "stamp"]
                arrived[i["kind"], round((stamp - record["start"]) / dt)] = i["arrival"]
        if any(arrived.get(k, math.inf) > due + 1e-9 for k in wanted):
            return step
    return None


def test_a_step_whose_context_reached_its_tick_late_is_disturbed():
    """The proprioception in time and the packet's age right are not enough: a tick that ran before its step's
    context arrived used the previous step's wind (the failure the wire test once hid)."""
    dt, start = 0.1, 10.0

    def inputs(step: int, late: tuple[str, ...] = ()) -> list[dict]:
        stamp = start + step * dt
        return [{"kind": kind, "outcome": "used", "arrival": stamp + (0.01 if kind in late else -0.05),
                 "message": {"capture_stamp" if kind == "camera" else "stamp": stamp}}
                for kind in ("context", "camera", "proprio")]

    def record(step: int, **changes) -> dict:
        return {"tick": step, "start": start, "skipped_steps": 0, "early": False, "proprio_age": 0.0004,
                "observation_age": 0, "inputs": inputs(step), **changes}

    trace = [{"step": s, "tick": s} for s in range(4)]
    ages = [0, 0, 0, 0]
    assert first_disturbed_step(trace, [record(s) for s in range(4)], dt, ages) is None
    late_context = [record(s) for s in range(4)]
    late_context[2]["inputs"] = [i for i in inputs(2) if i["kind"] != "context"]  # came at the next tick
    late_context[3]["inputs"] += [i for i in inputs(2) if i["kind"] == "context"]
    assert first_disturbed_step(trace, late_context, dt, ages) == 2
    rig_late = [record(s) for s in range(4)]  # the tick, late as well, still used it: the rig did not keep time
    rig_late[1]["inputs"] = inputs(1, late=("proprio",))
    assert first_disturbed_step(trace, rig_late, dt, ages) == 1
    assert first_disturbed_step(trace, [record(s) for s in range(4)] + [record(3, early=True)], dt, ages) == 3
    assert first_disturbed_step(trace[:2] + [{"step": 2, "tick": 1}], [record(s) for s in range(4)], dt, ages) == 2


@pytest.mark.slow
def test_two_trials_through_the_wire_match_the_in_process_agent(bundle, tmp_path):
    """Guaranteed by the design: every step whose timing both processes kept runs the in-process loop exactly, so
    up to the first disturbed step (none on a machine that keeps a 20 ms period) the commands are the in-process
    agent's bit for bit, and with no disturbed step the outcome is the same."""
    from swingrl.rig.bundle import load_bundle
    from swingrl.rig.log import read_log
    from swingrl.rig.replay import replay

    trials = [("L5", TUNING.start + 2, 0.0), ("L5", TUNING.start + 3, 0.3)]
    endpoint, epoch, log = free_endpoint(), time.monotonic(), tmp_path / "run.mcap"
    server = ServerProcess(bundle, endpoint, epoch, SCALE, log_path=log)
    try:
        with Link(connect=[endpoint], sends=["camera"]) as intruder:  # a third peer sends garbage first
            intruder.wait_for_receiver("camera", timeout=60)
            intruder.send_payload("camera", b"\xff not a message")
            intruder.send_payload("camera", messages.encode(messages.Trial(0.0, "end")))  # on the wrong key
            time.sleep(0.2)
        results = []
        for i, (level, episode, loss) in enumerate(trials):
            out = tmp_path / f"trial{i}.json"
            results.append(run_sim(endpoint, epoch, SCALE, level, episode, loss, stop=i == len(trials) - 1, out=out))
            results[-1]["trace"] = json.loads(out.read_text())["trace"]
        summary = server.finish(timeout=60)
    finally:
        server.kill()

    assert summary["stopped"] == "stop message" and summary["malformed"] == 2
    assert len(summary["trials"]) == len(trials)
    run = read_log(log)
    assert len(run.ticks) == summary["ticks"] + 1  # every tick, and the final zero command
    assert not replay(run, load_bundle(bundle).make_agent)
    make_agent, dt = load_bundle(bundle).make_agent, run.runtime.control_dt
    for (level, episode, loss), result, trial in zip(trials, results, summary["trials"]):
        steps, commands, c, trace = result["steps"], result["commands"], trial["counters"], result["trace"]
        assert isinstance(result["strict"], bool) and isinstance(result["seated_60s"], bool) and steps > 0
        # the rig's accounting: one latched command per step, never one from a later tick, and its counts
        assert [e["step"] for e in trace] == list(range(steps))
        assert all(e["tick"] is None or e["tick"] <= e["step"] for e in trace)
        assert commands["on_time"] == sum(e["tick"] == e["step"] for e in trace)
        assert commands["on_time"] + commands["late"] + commands["missing"] == steps
        # the controller's counters add up with what the rig sent: a tick per step (each step it missed counted),
        # every packet used (a late server may close the trial before the last step's tick)
        ran = c["ticks"] + c["skipped_steps"] - c["early_ticks"]
        assert ran in (steps, steps + 1) and c["packets_used"] <= result["published"]["camera"]
        for refused in ("dropped_old", "dropped_future", "duplicates", "rejected_nonfinite", "rejected_implausible",
                        "clock_jumps", "nonfinite_commands"):
            assert c[refused] == 0, (refused, c)
        # the in-process loop, exactly, as far as both sides kept time
        local = play_in_process(make_agent(), level, episode, injected_loss=loss)
        ticks = [record for record in run.ticks if record["start"] == result["start"]]
        disturbed = first_disturbed_step(trace, ticks, dt, local["observation_age"])
        kept = steps if disturbed is None else disturbed
        assert [e["velocity"] for e in trace[:kept]] == local["executed"][:kept]
        if disturbed is None:
            assert commands["on_time"] == steps and c["skipped_steps"] == c["early_ticks"] == 0
            assert c["ticks"] == steps + 1 and c["packets_used"] == result["published"]["camera"]
            for name in ("strict", "seated_60s", "failure", "steps", "benchmark_failure"):
                assert result[name] == local[name], name
        else:
            warnings.warn(f"{level} episode {episode}: the machine did not keep the ×{SCALE:g} clock from step "
                          f"{disturbed} of {steps} on ({commands}); compared up to there")


def test_a_trial_start_on_another_clock_is_reported_in_one_line(capsys):
    """Two sides given different epochs (the default: each its own start) would latch a clock-jump fault at the
    first tick; the server says why when the start arrives."""
    from swingrl.agents.methods import make_agent
    from swingrl.rig.runtime import RigController

    clock = RigClock.starting_now()
    server = Server(RigController(lambda: make_agent("prior", "L5")), clock, 0.1)
    server._handle(messages.Trial(clock.now() + 0.3, "start"))  # announced a few periods ahead: fine
    assert capsys.readouterr().err == ""
    server._handle(messages.Trial(clock.now() + 600.0, "start"))  # another epoch
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refused a trial start" in err[0] and "same --epoch and --time-scale" in err[0]
    server._handle(messages.Trial(1e300, "start"))  # far ahead: refused, no overflow, the server ticks on
    assert server.counters["refused_starts"] == 2 and server._pending_start == pytest.approx(clock.now() + 0.3, abs=1)


def test_the_server_publishes_a_command_every_tick_in_every_state_and_a_final_zero():
    """Idle before any trial, e-stopped while idle, then shut down: every tick sends a zero command with its mode
    and an expiry a few periods ahead, so a watchdog on the robot side sees a live controller."""
    from swingrl.agents.methods import make_agent
    from swingrl.rig.runtime import RigController

    controller = RigController(lambda: make_agent("prior", "L5"))
    server = Server(controller, RigClock(time.monotonic(), 20.0), 0.1)
    threading.Timer(0.05, server.on_payload, ("estop", messages.encode(messages.EStop(0.0, True)), 0.0)).start()
    threading.Timer(0.2, server.request_stop, ("test",)).start()
    sent = _Sent()
    assert server.run(sent) == "test"
    modes = [c.mode for c in sent.commands]
    assert len(sent.commands) >= 20 and modes[0] == "idle" and modes[-1] == "estop" and "estop" in modes
    assert all(c.velocity == (0.0, 0.0, 0.0) and c.tick == -1 for c in sent.commands)
    assert all(c.valid_until - c.stamp == pytest.approx(controller.runtime_config.command_lifetime)
               for c in sent.commands)


def test_rig_trials_resumes_from_its_records_after_a_kill_mid_line(tmp_path):
    """Trials already recorded are not played again, and a line cut by a kill is dropped, as `swingrl eval` does."""
    from swingrl.rig.trials import IN_PROCESS_FILE, TRIALS_FILE, TrialsConfig, run

    key = {"method": "swingrl", "injected_loss": 0.0, "episode": 0}
    wire = {**key, "strict": False, "seated_60s": True, "late_inputs": 3,
            "commands": {"on_time": 40, "late": 2, "missing": 0}}
    (tmp_path / TRIALS_FILE).write_text(json.dumps(wire) + "\n" + '{"method": "swingrl", "inj')
    (tmp_path / IN_PROCESS_FILE).write_text(json.dumps({**key, "strict": True, "seated_60s": True}) + "\n")
    report = run(TrialsConfig(out=tmp_path, trials=1, injected_loss=(0.0,), methods=("swingrl",)), progress=None)
    assert (tmp_path / TRIALS_FILE).read_text() == json.dumps(wire) + "\n"  # nothing played, the cut line gone
    row = next(line for line in report.read_text().splitlines() if line.startswith("| 0 | swingrl"))
    assert "0/1" in row and "1/1" in row and "1: 0 (2 late commands, 3 late inputs)" in row
    # 2 of 42 steps with a late command, 3 ticks before their inputs: this machine did not keep the ×10 clock
    first = report.read_text().splitlines()
    assert first[0] == "# Not Table IV: this machine did not keep the ×10 rig clock"
    assert "4.8 % of the steps had a late command and 7.1 % of the ticks ran before" in first[2]
    assert "--time-scale 2.5" in first[2] and row.endswith("| 4.8 %, 7.1 % |")


def test_rig_trials_titles_its_report_table_iv_only_on_a_machine_that_kept_the_clock():
    from swingrl.rig.trials import TrialsConfig, clock_fractions, clock_verdict

    kept = {"late_inputs": 0, "commands": {"on_time": 399, "late": 1, "missing": 0}}  # 0.25 % late
    late = {"late_inputs": 30, "commands": {"on_time": 90, "late": 5, "missing": 5}}  # 10 % and 30 %
    assert clock_fractions(late) == {"late_command_fraction": 0.1, "late_input_fraction": 0.3}
    cfg = TrialsConfig(trials=2, time_scale=10.0)
    assert clock_verdict(cfg, [kept, kept])[0] == "# Table IV through the wire"
    verdict = clock_verdict(cfg, [kept, late])  # over the run's 500 steps: 2.2 % and 6 %
    assert verdict[0].startswith("# Not Table IV") and "2.2 % of the steps" in verdict[2] and "6.0 %" in verdict[2]
    real_time = clock_verdict(TrialsConfig(time_scale=1.0), [late])[2]
    assert "--priority" in real_time and "not Table IV through the wire" in real_time
