"""The supervisor's invariants as properties over random message sequences (Hypothesis), not scripted examples.

A simulated robot executes every command as the rig side must (its newest command until the command's
``valid_until``, then rest), and reports its true position, sometimes late, duplicated, missing, or drowned in
garbage (NaN, absurd magnitudes, forged jumps, future stamps); the camera sends packets of a payload hanging below
it, and garbage; e-stops, trial starts and ends, floods and clock gaps come at random; the policy proposes anything,
NaN included. Whatever the sequence:

* no exception escapes, and every command's speed is within ``max_speed`` per axis;
* in fault, estop, idle, stop and wait the command is exactly zero; in hold it never points down;
* in run and hold, each axis changes by at most ``max_accel`` × one period from the last command of an earlier
  control step, or is zero (a stop);
* the robot, starting inside the workspace box, never leaves it.

CI runs a few examples (profile "ci"); ``SWINGRL_PROPERTY_PROFILE=long python -m pytest
tests/test_supervisor_properties.py`` runs the long profile. The wire decoder is a property too: any bytes give a
message or a MessageError, nothing else.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rig_helpers import CONTEXT, Constant, Recorder

from swingrl.agents.base import Agent
from swingrl.rig import messages
from swingrl.rig.config import RuntimeConfig, SupervisorConfig
from swingrl.rig.messages import CameraPacket, EStop, Proprio
from swingrl.rig.runtime import RigController
from swingrl.rig.supervisor import ZERO_MODES

settings.register_profile("ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("SWINGRL_PROPERTY_PROFILE", "ci"))

CFG, RUNTIME = SupervisorConfig(), RuntimeConfig()
DT = RUNTIME.control_dt
TOLERANCE = 1e-9
LOW, HIGH = np.array(CFG.workspace_min), np.array(CFG.workspace_max)
SPEED = np.array(CFG.max_speed)
CHANGE = np.array(CFG.max_accel) * DT

velocity = st.tuples(*[st.one_of(st.floats(-2.0, 2.0), st.sampled_from([np.nan, np.inf, 1e300]))] * 3)
EVENTS = st.one_of(
    st.tuples(st.just("tick"), st.one_of(st.floats(0.0, 0.35), st.sampled_from([DT, DT, DT, 1.2]))),
    st.tuples(st.just("proprio"), st.sampled_from(["honest", "honest", "late", "nan", "absurd", "jump", "future"])),
    st.tuples(st.just("camera"), st.sampled_from(["honest", "honest", "nan", "absurd", "far", "future"])),
    st.tuples(st.just("estop"), st.booleans(), st.floats(-1.0, 1.0)),
    st.tuples(st.just("propose"), velocity),
    st.tuples(st.just("flood"), st.integers(1, 200)),
    st.tuples(st.just("start")),
    st.tuples(st.just("end")),
)


class Robot:
    """The rig side as docs/rig.md requires it: the newest command executes until it expires, then rest."""

    def __init__(self, position):
        self.position, self.command = np.array(position, dtype=float), None

    def advance(self, t0: float, t1: float) -> None:
        if self.command is not None:
            until = min(t1, self.command.valid_until)
            if until > t0:
                self.position += np.array(self.command.velocity) * (until - t0)


def _camera(t: float, robot: Robot, kind: str) -> CameraPacket:
    x, y, z = robot.position
    height = z - 0.1775 - 0.5 - 0.01  # hanging on taut 0.5 m cables below the plate
    packet = CameraPacket(t, (0.0, 0.0), (0.0, 0.0), height, 0.0, (x, y), 0.0, 0.0)
    if kind == "nan":
        return CameraPacket(t, (np.nan, 0.0), (0.0, 0.0), height, 0.0, (x, y), 0.0, 0.0)
    if kind == "absurd":
        return CameraPacket(t, (0.0, 0.0), (0.0, 0.0), height, 0.0, (1e6, y), 0.0, 0.0)
    if kind == "far":
        return CameraPacket(t, (0.0, 0.0), (0.0, 0.0), height, 0.0, (x + 2.0, y), 0.0, 0.0)
    if kind == "future":
        return CameraPacket(t + 5.0, (0.0, 0.0), (0.0, 0.0), height, 0.0, (x, y), 0.0, 0.0)
    return packet


def _proprio(t: float, robot: Robot, kind: str) -> Proprio:
    p = tuple(float(v) for v in robot.position)
    v = (0.0, 0.0, 0.0) if robot.command is None else robot.command.velocity
    return {"honest": Proprio(t, p, v), "late": Proprio(t - 0.15, p, v), "nan": Proprio(t, (np.nan, p[1], p[2]), v),
            "absurd": Proprio(t, (1e308, p[1], p[2]), v), "jump": Proprio(t, (p[0] - 0.5, p[1], p[2]), v),
            "future": Proprio(t + 3.0, p, v)}[kind]


@given(st.lists(EVENTS, max_size=70))
def test_supervisor_invariants_hold_over_random_message_sequences(events):
    controller = Constant((0.1, 0.0, -0.04))
    rig = RigController(lambda: Agent(Recorder(), controller), CFG, RUNTIME)
    robot, t = Robot((0.0, 0.0, 1.0)), 10.0
    rig.start(t)
    rig.on_message(CONTEXT, t)
    previous: dict[int, np.ndarray] = {}  # this trial's last command at each control step
    for event in events:
        kind = event[0]
        if kind == "tick":
            robot.advance(t, t + event[1])
            t += event[1]
            command = rig.tick(t)
            robot.command = command
            v = np.array(command.velocity)
            assert np.all(np.abs(v) <= SPEED + TOLERANCE), command
            if command.mode in ZERO_MODES:
                assert np.all(v == 0.0), command
            else:
                assert command.mode in ("run", "hold"), command
                if command.mode == "hold":
                    assert v[2] >= 0.0, command
                earlier = [step for step in previous if step < command.tick]
                if earlier:
                    change = np.abs(v - previous[max(earlier)])
                    assert np.all((change <= CHANGE + TOLERANCE) | (v == 0.0)), (command, previous[max(earlier)])
            if command.tick >= 0:
                previous[command.tick] = v
            assert np.all(robot.position >= LOW - TOLERANCE) and np.all(robot.position <= HIGH + TOLERANCE), \
                robot.position
        elif kind == "proprio":
            rig.on_message(_proprio(t, robot, event[1]), t)
        elif kind == "camera":
            rig.on_message(_camera(t - 0.05, robot, event[1]), t)
        elif kind == "estop":
            rig.on_message(EStop(t + event[2], event[1]), t)
        elif kind == "propose":
            controller.velocity = np.array(event[1], dtype=float)
        elif kind == "flood":
            for k in range(event[1]):
                rig.on_message(_camera(t - 0.05 - 1e-4 * k, robot, "honest"), t)
        elif kind == "start":
            rig.start(t)
            previous = {}
        else:
            rig.end()
            previous = {}


def test_the_box_property_is_not_vacuous():
    """A constant push towards the box's edge for long enough reaches it without crossing it (the box, not the
    other rules, is what stops the robot)."""
    controller = Constant((0.3, 0.0, 0.0))
    rig = RigController(lambda: Agent(Recorder(), controller), CFG, RUNTIME)
    robot, t = Robot((0.0, 0.0, 1.0)), 10.0
    rig.start(t)
    rig.on_message(CONTEXT, t)
    for _ in range(60):
        rig.on_message(_proprio(t, robot, "honest"), t)
        rig.on_message(_camera(t - 0.05, robot, "honest"), t)
        robot.advance(t, t + DT)
        t += DT
        robot.command = rig.tick(t)
        assert robot.position[0] <= HIGH[0] + TOLERANCE
    assert robot.position[0] > HIGH[0] - 0.1 and rig.counters["workspace_clamps"] > 0


def test_without_proprio_the_dead_reckoned_box_still_holds_and_the_mode_stops():
    """Proprioception cut while the camera streams: the box is checked where the commands have taken the end
    effector, and the mode goes to stop once proprio is older than proprio_stale_after (its ceiling, 1 s, here:
    long enough for the newest measurement to be 0.2 m behind)."""
    controller = Constant((0.3, 0.0, 0.0))
    cfg = SupervisorConfig(proprio_stale_after=1.0)
    rig = RigController(lambda: Agent(Recorder(), controller), cfg, RUNTIME)
    robot, t = Robot((0.45, 0.0, 1.0)), 10.0
    rig.start(t)
    rig.on_message(CONTEXT, t)
    rig.on_message(_proprio(t, robot, "honest"), t)
    modes = []
    for _ in range(40):
        rig.on_message(_camera(t - 0.05, robot, "honest"), t)
        robot.advance(t, t + DT)
        t += DT
        robot.command = rig.tick(t)
        modes.append(robot.command.mode)
        assert robot.position[0] <= HIGH[0] + TOLERANCE
    assert modes[-1] == "stop" and "run" in modes[:3]


@given(st.one_of(st.binary(max_size=600), st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=8)),
    lambda children: st.one_of(st.lists(children, max_size=4), st.dictionaries(st.text(max_size=8), children,
                                                                                max_size=4)),
    max_leaves=12).map(lambda obj: json.dumps(obj).encode())))
def test_any_payload_decodes_or_is_a_message_error(payload):
    try:
        messages.decode(payload)
    except messages.MessageError:
        pass


@pytest.mark.parametrize("payload", [
    b'{"kind": ["camera"], "version": 2}',  # an unhashable kind
    b'{"kind": "proprio", "version": 2, "stamp": 1' + b"0" * 400 + b', "ee_position": [0, 0, 1], '
    b'"ee_velocity": [0, 0, 0]}',  # an integer of 400 digits
    b"[" * 5000 + b"]" * 5000,  # deep nesting
    b'{"kind": "estop", "stamp": 1.0, "engaged": false}',  # no schema version
    b'{"kind": "estop", "version": 1, "stamp": 1.0, "engaged": false}',  # an older schema version
    b'{"kind": "estop", "version": true, "stamp": 1.0, "engaged": false}',
    b" " * 5000,
])
def test_malformed_payloads_are_message_errors_in_one_short_line(payload):
    with pytest.raises(messages.MessageError) as err:
        messages.decode(payload)
    assert "\n" not in str(err.value) and len(str(err.value)) < 300
