"""Faults on the rig: the simulated rig's expiry rule and stopping rule, its fault hooks, the relay that cuts the
network, a log cut by a kill read back, and one fault trial through the wire (the server killed mid-descent)."""

from __future__ import annotations

import math
import socket
import time

import pytest
from rig_helpers import scripted

from swingrl.cli import main as cli
from swingrl.episodes import TUNING
from swingrl.rig import messages
from swingrl.rig.faults import REST_SPEED, REST_WITHIN, FaultsConfig, Relay, limits_exceeded, play_fault
from swingrl.rig.config import SupervisorConfig
from swingrl.rig.log import TickLog, read_log
from swingrl.rig.simrig import RigFaults, _CommandInbox, play_trial, rig_level
from swingrl.sim.config import ActuationLimits

DT = 0.1
LIMITS = ActuationLimits()
STOPPING = max(LIMITS.max_speed / LIMITS.max_accel)  # s: the stopping rule's longest deceleration (0.3 s)


class VirtualClock:
    """A rig clock that jumps to whatever time is slept until: a trial plays as fast as its physics."""

    scale = 1.0

    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, rig_time: float) -> None:
        self.t = max(self.t, rig_time)


class Recorder:
    """A link that keeps what the rig sends, with the rig time it was sent at."""

    def __init__(self, clock: VirtualClock):
        self.clock, self.sent, self.payloads = clock, [], []

    def send(self, message) -> None:
        self.sent.append((self.clock.now(), message))

    def send_payload(self, kind: str, payload: bytes) -> None:
        self.payloads.append((kind, payload))


def command(stamp: float, tick: int, velocity=(0.1, -0.1, -0.05), lifetime: float = 0.3, mode: str = "run"):
    return messages.Command(stamp, tick, velocity, mode, stamp + lifetime)


def play(commands, abandon_after: float = 2.0, faults: RigFaults = RigFaults()):
    """A trial of L5 tuning episode 10040 on a virtual clock, the rig receiving ``commands(start)``: pairs of
    (arrival, command); the result, the trace and what the rig sent."""
    clock, inbox = VirtualClock(), _CommandInbox()
    link = Recorder(clock)

    def deliver(start: float) -> None:
        for arrival, c in commands(start):
            inbox.on_payload("command", messages.encode(c), arrival)

    result, trace = play_trial(link, inbox, clock, rig_level("L5"), TUNING.start + 40, 0, 0.5, faults=faults,
                               abandon_after=abandon_after, on_start=deliver)
    return result, trace, link


# ---------------------------------------------------------------------------------------------- the rig's rules
def test_a_command_runs_until_its_expiry_then_the_end_effector_comes_to_rest_and_the_trial_ends():
    """The last command of a controller that died at tick 0 executes while it is valid for a whole period and never
    after; then the rig commands zero and its limits stop the end effector within the stopping rule's 0.3 s. A
    command that arrives after its expiry, or stamped after the rig latched it (from the future), is not executed."""
    def commands(start):
        return [(start + 0.002, command(start + 0.001, 0)),
                (start + 0.97, command(start + 0.5, 5)),  # arrives after its period: expired
                (start + 1.5, command(start + 5.0, 50))]  # stamped after every latch that sees it

    result, trace, _ = play(commands)
    start = result["start"]
    assert [e["valid"] for e in trace[:3]] == [True, True, False]
    assert [e["velocity"] for e in trace[:2]] == [[0.1, -0.1, -0.05]] * 2 and not any(e["valid"] for e in trace[2:])
    assert all(e["velocity"] == [0.0, 0.0, 0.0] and e["tick"] is None for e in trace[2:])
    assert trace[10]["mode"] == "run" and trace[15]["mode"] == "run"  # held, not executed
    assert result["commands"]["invalid"] == len(trace) - 2 and result["commands"]["missing"] == len(trace) - 2
    # executed from T_1 to T_3 <= valid_until (start + 0.301): at rest by then plus the deceleration
    rest = next(start + e["step"] * DT for e in trace[2:] if max(map(abs, e["ee_velocity"])) < REST_SPEED)
    assert rest <= start + 0.301 + STOPPING + 1e-9
    assert all(max(map(abs, e["ee_velocity"])) < REST_SPEED for e in trace if start + e["step"] * DT >= rest)
    # held no valid motion command for abandon_after (2 s) from step 2 on: the trial ends, abandoned
    assert result["ended"] == "abandoned" and result["failure"] == "abandoned" and not result["seated_60s"]
    assert len(trace) == 2 + round(2.0 / DT) and not result["premature_contact"]
    assert not limits_exceeded(trace, SupervisorConfig(), DT)


def test_a_zero_mode_command_is_a_stop_and_a_late_command_is_bridged_once():
    def commands(start):
        return [(start + 0.002 + k * DT, command(start + 0.001 + k * DT, k)) for k in (0, 2)] + \
               [(start + 0.302, command(start + 0.301, 3, velocity=(0.2, 0.0, 0.0), mode="estop"))]

    result, trace, _ = play(commands, abandon_after=0.5)
    assert [e["tick"] for e in trace[:4]] == [0, 0, 2, 3]  # tick 1 never came: tick 0's command bridged it
    assert [e["valid"] for e in trace[:4]] == [True] * 4 and trace[3]["mode"] == "estop"
    assert trace[3]["velocity"] == [0.0, 0.0, 0.0]  # a zero mode commands zero, whatever its velocity says
    assert trace[4]["tick"] == 3 and trace[4]["valid"]  # the stop is held, and bridges a period too
    # no motion from step 3 on: abandoned after 0.5 s of it (steps 3 … 7), steps 5 … 7 without a valid command
    assert len(trace) == 8 and result["ended"] == "abandoned"
    assert result["commands"] == {**result["commands"], "on_time": 3, "late": 2, "missing": 3, "invalid": 3}


def test_the_rigs_own_faults_cut_a_stream_and_skew_its_clock_from_the_fault_on():
    def healthy(start):  # a command every tick, each on time
        return [(start + k * DT + 0.002, command(start + k * DT + 0.001, k)) for k in range(40)]

    result, trace, link = play(healthy, abandon_after=1.0, faults=RigFaults(cut=("camera",), skew=2.0, at=0.5))
    start = result["start"]
    # the skewed clock sees every command expired from the fault on (step 4's executes from T_5 = the fault)
    assert [e["valid"] for e in trace] == [True] * 4 + [False] * 10 and result["ended"] == "abandoned"
    proprio = [m for _, m in link.sent if isinstance(m, messages.Proprio)]
    assert [round(m.stamp - start, 9) for m in proprio] == [round(k * DT + (2.0 if k >= 5 else 0.0), 9)
                                                              for k in range(len(proprio))]
    assert all(t < start + 0.5 for t, m in link.sent if isinstance(m, messages.CameraPacket))
    assert list(result["faults"]["cut"]) == ["camera"] and result["published"]["camera"] >= 1


def test_the_rig_refuses_bad_fault_options_in_one_line(capsys):
    for bad, message in (({"cut": ("wind",)}, "--cut"), ({"skew": math.nan}, "--skew"),
                         ({"flood": -1}, "--flood"), ({"at": -1.0}, "--fault-at")):
        with pytest.raises(ValueError, match=message):
            RigFaults(**bad)
    assert cli(["rig", "sim", "--skew", "nan"]) == 2 and "--skew" in capsys.readouterr().err
    with pytest.raises(ValueError, match="tuning episodes"):
        FaultsConfig(episodes=(5,)).validate()
    assert cli(["rig", "faults", "--episodes", "3"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------------------------- the relay
def test_the_relay_forwards_both_ways_and_holds_what_is_sent_during_a_cut():
    with socket.create_server(("127.0.0.1", 0)) as server, Relay(server.getsockname()[1]) as relay:
        with socket.create_connection(("127.0.0.1", relay.port), timeout=5) as client:
            upstream, _ = server.accept()
            with upstream:
                upstream.settimeout(5)
                client.sendall(b"hello")
                assert upstream.recv(100) == b"hello"
                upstream.sendall(b"back")
                assert client.recv(100) == b"back"
                relay.cut(0.5)
                time.sleep(0.05)  # the relay is in its pause
                cut = time.monotonic()
                client.sendall(b"late")
                upstream.settimeout(0.2)
                with pytest.raises(TimeoutError):
                    upstream.recv(100)  # nothing goes through during the cut …
                upstream.settimeout(5)
                assert upstream.recv(100) == b"late"  # … and what was sent arrives after it
                assert time.monotonic() - cut >= 0.4


# ---------------------------------------------------------------------------------------------- a cut log
def _ticks(log: TickLog, count: int) -> None:
    from rig_helpers import CONTEXT, at, camera, proprio

    rig, _, _ = scripted(log=log)
    for step in range(count):
        for message in (proprio(at(step)), CONTEXT, camera(at(step))):
            rig.on_message(message, at(step))
        rig.tick(at(step))


def test_a_log_cut_by_a_kill_gives_every_complete_tick_and_says_it_was_cut(tmp_path):
    path = tmp_path / "run.mcap"
    log = TickLog(path, agent={"method": "prior", "level": "L5"})
    try:
        _ticks(log, 60)
        alive = read_log(path)  # as a kill -9 leaves it: no footer, the last chunk unwritten
    finally:
        log.close()
    done = read_log(path)
    assert not done.truncated and [t["tick"] for t in done.ticks] == list(range(60))
    assert alive.truncated and 10 <= len(alive.ticks) < 60 and alive.ticks == done.ticks[:len(alive.ticks)]
    assert alive.supervisor == done.supervisor and alive.runtime == done.runtime
    data = path.read_bytes()
    for fraction in (0.4, 0.8, 0.999):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[:int(len(data) * fraction)])
        run = read_log(cut)
        assert run.truncated and run.ticks == done.ticks[:len(run.ticks)]
    (tmp_path / "bad.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not a readable MCAP log"):
        read_log(tmp_path / "bad.mcap")


# ---------------------------------------------------------------------------------------------- through the wire
@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    from swingrl.rig.bundle import export

    return export("swingrl", tmp_path_factory.mktemp("bundle") / "swingrl")


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_server_killed_mid_descent_leaves_the_end_effector_at_rest_within_a_second(bundle, tmp_path):
    cfg = FaultsConfig(out=tmp_path, faults=("kill",), time_scale=5.0)
    record = play_fault(cfg, "kill", cfg.episodes[0], bundle, tmp_path / "kill.mcap", tmp_path / "kill.json")
    assert record["done"][0]["what"] == "SIGKILL" and record["server"]["error"] == "killed by SIGKILL"
    assert record["rest_after"] is not None and record["rest_after"] <= REST_WITHIN, record["transitions"]
    assert record["rest_final"] is not None and record["rest_final"] <= REST_WITHIN  # and it stays at rest
    assert not record["limits_exceeded"]
    assert record["detected"][0].startswith("rig: no valid command") and record["aim_met"]
    assert max(record["peak_commanded"]) > 0.01  # it was moving when the server died
    assert record["outcome"]["ended"] == "abandoned" and not record["premature_contact"]
    assert record["log"]["readable"] and record["log"]["truncated"] and record["log"]["trial_ticks"] > 0
