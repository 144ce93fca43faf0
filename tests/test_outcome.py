"""The outcome rules (swingrl.sim.task): swing metrics, pin evidence, failure precedence, termination."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swingrl.sim.config import OutcomeConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.geometry import GRAVITY
from swingrl.sim.scenario import StartPose
from swingrl.sim.task import failure_of, outcome, pins, swing_metrics

from helpers import calm

OC = OutcomeConfig()
LIMIT = 0.0075 + OC.entry_tolerance  # L1's clearance + tolerance


# --- swing metrics ----------------------------------------------------------------------------------------
def test_swing_energy_has_its_potential_and_kinetic_parts():
    length, mass, theta = 0.5, 6.0, 0.1
    angle, energy = swing_metrics((length * math.sin(theta), 0.0), (0.0, 0.0), length, mass, GRAVITY)
    assert angle == pytest.approx(theta)
    assert energy == pytest.approx(mass * GRAVITY * length * (1 - math.cos(theta)))  # at rest: all potential
    angle, energy = swing_metrics((0.0, 0.0), (0.3, -0.4), length, mass, GRAVITY)
    assert angle == 0.0 and energy == pytest.approx(0.5 * mass * 0.25)  # hanging straight: all kinetic
    assert swing_metrics((2.0, 0.0), (0.0, 0.0), length, mass, GRAVITY)[0] == pytest.approx(math.pi / 2)


def test_a_released_swing_starts_with_its_potential_energy():
    tilt = math.radians(3.0)
    start = StartPose(ee_offset=(0.0, 0.0), swing_tilt=tilt, swing_velocity=(0.0, 0.0), tilt_direction=0.3)
    scenario = calm("L1", start=start)
    _, info = HoistEnv("L1").reset(options={"scenario": scenario})
    p = scenario.physical
    expected = p.payload_mass * GRAVITY * p.cable_length * (1 - math.cos(tilt))
    assert info["swing_angle"] == pytest.approx(tilt, rel=0.02)
    assert info["swing_energy"] == pytest.approx(expected, rel=0.05)


# --- pin evidence -----------------------------------------------------------------------------------------
def sensors(substeps=3, contact=(0, 0, 0, 0), rel_xy=(0.0, 0.0), depth=-0.01):
    """Per-substep pin sensors: the same contact flags and socket-mouth offsets in every substep."""
    c = np.tile(np.asarray(contact, dtype=float), (substeps, 1))
    rel = np.tile([rel_xy[0], rel_xy[1], depth] * 4, (substeps, 1))
    return c, rel


def test_all_pins_inside_low_and_level_is_seated():
    contact, rel = sensors(contact=(1, 1, 0, 0))  # touching a pin inside its socket is fine
    e = pins(OC, contact, rel, LIMIT, low=True, tilt=0.01, rest_steps=0)
    assert e.seated and not e.touched_unentered and e.rest_steps == 0
    assert not pins(OC, contact, rel, LIMIT, low=True, tilt=OC.seat_max_tilt * 1.1, rest_steps=0).seated
    assert not pins(OC, contact, rel, LIMIT, low=False, tilt=0.01, rest_steps=0).seated


def test_touching_a_pin_outside_its_socket_is_premature_contact_and_counts_towards_resting():
    contact, rel = sensors(contact=(1, 0, 0, 0), rel_xy=(2 * LIMIT, 0.0), depth=0.002)  # on a pin top
    e = pins(OC, contact, rel, LIMIT, low=False, tilt=0.0, rest_steps=4)
    assert e.touched_unentered and e.rest_steps == 5 and not e.seated


def test_far_above_the_pins_without_contact_there_is_no_evidence():
    contact, rel = sensors(rel_xy=(2 * LIMIT, 0.0), depth=0.1)
    assert pins(OC, contact, rel, LIMIT, low=False, tilt=0.0, rest_steps=7) == (False, 0, False)


# --- failures and termination -----------------------------------------------------------------------------
def failure(**changes):
    facts = dict(unstable=False, seated=False, tilt=0.0, payload_distance=0.01, ee_distance=0.01, cable_room=0.4,
                 min_cable_room=0.25, rest_steps=0, step=10, horizon=300)
    return failure_of(OC, **{**facts, **changes})


def test_failure_rules_and_their_precedence():
    assert failure() is None
    assert failure(unstable=True, seated=True) == "simulator_unstable"
    assert failure(seated=True, step=300) is None  # seating on the last step is a success
    assert failure(tilt=OC.max_tilt * 1.01, payload_distance=1.0) == "excessive_tilt"
    assert failure(payload_distance=OC.workspace_radius * 1.01) == "workspace_exit"
    assert failure(ee_distance=OC.workspace_radius * 1.01) == "workspace_exit"
    assert failure(cable_room=0.2) == "workspace_exit"  # slack cables
    assert failure(rest_steps=OC.rest_on_pin_steps - 1) is None
    assert failure(rest_steps=OC.rest_on_pin_steps, step=300) == "resting_on_pin"
    assert failure(step=299) is None and failure(step=300) == "timeout"


def test_only_a_timeout_truncates():
    assert outcome(True, False, None) == (True, True, None, True, False)
    assert outcome(True, True, None) == (True, False, None, True, False)  # broad only
    assert outcome(False, False, "timeout") == (False, False, "timeout", False, True)
    assert outcome(False, True, "resting_on_pin") == (False, False, "resting_on_pin", True, False)
    assert outcome(False, False, None) == (False, False, None, False, False)


def test_recorded_swing_energy_of_a_free_swing_matches_the_pendulum_formula():
    """Every step of a released swing: info's E equals ½m|ṙ|² + mgL(1 − cos θ), θ = arcsin(|r|/L), from the state."""
    start = StartPose(ee_offset=(0.0, 0.0), swing_tilt=math.radians(4.0), swing_velocity=(0.05, -0.02),
                      tilt_direction=1.1)
    scenario = calm("L1", start=start)
    env = HoistEnv("L1")
    _, info = env.reset(options={"scenario": scenario})
    m, length = scenario.physical.payload_mass, scenario.physical.cable_length
    kinetic_share = []
    for _ in range(30):  # 3 s of free swing, the end effector held still
        _, _, terminated, truncated, info = env.step(np.zeros(3))
        s = info["state"]
        r, r_dot = np.hypot(*s[0:2]), s[2:4]
        theta = math.asin(min(r / length, 1.0))
        expected = 0.5 * m * float(r_dot @ r_dot) + m * GRAVITY * length * (1.0 - math.cos(theta))
        assert info["swing_energy"] == pytest.approx(expected, rel=0.01)
        kinetic_share.append(0.5 * m * float(r_dot @ r_dot) / expected)
        assert not (terminated or truncated)
    assert min(kinetic_share) < 0.2 and max(kinetic_share) > 0.8  # a real swing: both terms carry the energy
