"""Each rule of the safety supervisor, driven through the runtime with scripted messages; and the default staleness
thresholds against the camera gaps of the simulated channels."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rig_helpers import CONTEXT, DT, at, camera, feed, proprio, ready, scripted

from swingrl import spaces
from swingrl.rig.config import SupervisorConfig
from swingrl.rig.messages import CameraAlive, CameraPacket, Command, Context, EStop
from swingrl.rig.supervisor import COUNTERS, Supervisor, new_counters

NAN, INF = float("nan"), float("inf")


def test_speed_limit_clips_each_axis_of_the_final_command():
    cfg = SupervisorConfig(max_accel=(5.0, 5.0, 5.0))
    rig, _, _ = scripted((0.5, -0.05, -0.4), supervisor=cfg)
    assert ready(rig).velocity == (0.3, -0.05, -0.15)
    assert rig.counters["limited"] == 1


def test_acceleration_limit_bounds_the_change_between_two_commands():
    rig, _, controller = scripted((0.3, 0.0, -0.15))
    assert ready(rig).velocity == pytest.approx((0.1, 0.0, -0.05))  # from rest: max_accel × 0.1 s
    feed(rig, proprio(at(1)), arrival=at(1))
    assert rig.tick(at(1)).velocity == pytest.approx((0.2, 0.0, -0.1))
    controller.velocity = np.array([0.25, 0.0, -0.1])  # within the limits now: passes unchanged
    feed(rig, proprio(at(2)), arrival=at(2))
    assert rig.tick(at(2)).velocity == (0.25, 0.0, -0.1)
    assert rig.counters["limited"] == 2


def test_commands_within_the_limits_up_to_rounding_pass_bit_for_bit():
    counters = new_counters()
    sup = Supervisor(SupervisorConfig(), DT, counters)
    sup.previous = np.array([0.1, -0.2, -0.04])
    proposal = sup.previous + np.array([0.1, -0.1, -0.05])  # the largest change allowed, y at the speed limit
    assert proposal[1] < -0.3  # -0.30000000000000004: over the limit by rounding only
    assert np.array_equal(sup.command(proposal.copy(), "run", 0, (0.0, 0.0, 1.0)), proposal)
    assert counters["limited"] == 0
    assert sup.command(np.array([0.2, -0.3 - 1e-6, -0.09]), "run", 0, (0.0, 0.0, 1.0))[1] == -0.3
    assert counters["limited"] == 1


def test_workspace_box_zeroes_an_axis_that_would_leave_it_and_keeps_the_others():
    rig, _, _ = scripted((0.1, -0.1, -0.04))
    feed(rig, proprio(at(0), x=0.595, y=0.595, z=1.0), CONTEXT, camera(at(0), x=0.595, y=0.595), arrival=at(0))
    command = rig.tick(at(0))
    assert command.velocity == (0.0, -0.1, -0.04)  # x would cross 0.6 m within a period; y moves back in
    assert rig.counters["workspace_clamps"] == 1
    low = SupervisorConfig(workspace_min=(-0.6, -0.6, 0.5))
    rig, _, _ = scripted((0.1, -0.1, -0.04), supervisor=low)
    feed(rig, proprio(at(0), z=0.502), CONTEXT, camera(at(0), height=0.0), arrival=at(0))  # at the box's floor
    assert rig.tick(at(0)).velocity == pytest.approx((0.1, -0.1, 0.0))


def test_a_stale_camera_holds_the_descent_then_stops():
    cfg = SupervisorConfig()
    rig, recorder, _ = scripted((0.1, 0.0, -0.04))
    ready(rig, 0)
    modes = {}
    for step in range(1, 60):
        feed(rig, proprio(at(step)), arrival=at(step))
        command = rig.tick(at(step))
        modes.setdefault(command.mode, (step, command.velocity))
    hold_step, hold_velocity = modes["hold"]
    stop_step, stop_velocity = modes["stop"]
    assert hold_step * DT > cfg.hold_after and (hold_step - 1) * DT <= cfg.hold_after + 1e-9
    assert hold_velocity == (0.1, 0.0, 0.0)  # horizontal control continues, no descent
    assert stop_step * DT > cfg.stop_after and (stop_step - 1) * DT <= cfg.stop_after + 1e-9
    assert stop_velocity == (0.0, 0.0, 0.0)
    assert rig.counters["stale_holds"] == 1 and rig.counters["stale_stops"] == 1
    assert rig.status()["mode"] == "stop"
    assert recorder.commands[hold_step][2] == 0.0  # the agent is told what was executed
    feed(rig, proprio(at(60)), camera(at(60)), arrival=at(60))  # the camera is back
    assert rig.tick(at(60)).mode == "run"


def test_no_camera_since_the_start_stops_and_reports_it():
    rig, _, _ = scripted()
    feed(rig, proprio(at(0)), CONTEXT, arrival=at(0))
    modes = [rig.tick(at(step)).mode for step in range(60)]
    assert modes[0] == "wait" and modes[-1] == "stop" and rig.counters["stale_stops"] == 1


def test_stale_proprioception_stops():
    rig, _, _ = scripted()
    ready(rig, 0)
    modes = []
    for step in range(1, 60):
        feed(rig, camera(at(step)), arrival=at(step))
        modes.append(rig.tick(at(step)).mode)
    assert modes[0] == "run" and modes[-1] == "stop" and "hold" not in modes


@pytest.mark.parametrize("bad", [
    CameraPacket(at(1), (NAN, 0.0), (0.0, 0.0), 0.3, 0.0, (0.01, 0.0), 0.0, 0.0),
    CameraPacket(at(1), (0.0, 0.0), (0.0, 0.0), INF, 0.0, (0.01, 0.0), 0.0, 0.0),
    CameraPacket(NAN, (0.0, 0.0), (0.0, 0.0), 0.3, 0.0, (0.01, 0.0), 0.0, 0.0),
])
def test_nonfinite_packets_are_rejected_and_never_reach_the_estimator(bad):
    rig, recorder, _ = scripted()
    ready(rig, 0)
    feed(rig, bad, proprio(at(1)), arrival=at(1))
    rig.tick(at(1))
    assert rig.counters["rejected_nonfinite"] == 1 and rig.counters["packets_used"] == 1
    assert recorder.ages[-1] == 1 and np.isfinite(recorder.seen[-1]["packet"]).all()


def test_a_physically_implausible_jump_is_rejected_until_enough_time_explains_it():
    cfg = SupervisorConfig()
    rig, recorder, _ = scripted()
    ready(rig, 0, x=0.0)
    jump = cfg.max_payload_speed * DT * 1.5  # 1.5× what the payload can move in one period
    feed(rig, camera(at(1), x=jump), proprio(at(1)), arrival=at(1))
    rig.tick(at(1))
    assert rig.counters["rejected_implausible"] == 1
    assert recorder.seen[-1]["packet"][spaces.PAYLOAD_OFFSET][0] == 0.0
    feed(rig, camera(at(2), x=jump), proprio(at(2)), arrival=at(2))  # two periods after the last accepted one
    rig.tick(at(2))
    assert rig.counters["rejected_implausible"] == 1 and recorder.seen[-1]["packet"][spaces.PAYLOAD_OFFSET][0] == jump


def test_nonfinite_proprio_and_bad_contexts_are_rejected():
    rig, recorder, _ = scripted()
    feed(rig, proprio(at(0), x=NAN), Context(0.0, -0.5, 6.0, (0.0, 0.0)), Context(0.0, 0.5, INF, (0.0, 0.0)),
         camera(at(0)), arrival=at(0))
    assert rig.tick(at(0)).mode == "wait"  # nothing usable: the packet cannot be checked without proprio, context
    assert rig.counters["rejected_nonfinite"] == 2 and rig.counters["rejected_implausible"] == 1
    assert rig.counters["unverifiable"] == 1
    feed(rig, proprio(at(1)), Context(at(1), 0.5, 6.0, (1.0, 0.0)), Context(at(0.5), 0.6, 6.0, (0.0, 0.0)),
         camera(at(1)), arrival=at(1))
    assert rig.tick(at(1)).mode == "run"
    assert rig.counters["dropped_old"] == 1 and recorder.seen[-1]["context"].tolist() == [0.5, 6.0, 1.0, 0.0]


def test_estop_latches_a_zero_command_until_an_explicit_reset_even_across_a_restart():
    rig, _, _ = scripted()
    ready(rig, 0)
    feed(rig, EStop(at(1), True), proprio(at(1)), arrival=at(1))
    assert rig.tick(at(1)).velocity == (0.0, 0.0, 0.0)
    for step in (2, 3):
        feed(rig, proprio(at(step)), camera(at(step)), arrival=at(step))
        assert rig.tick(at(step)).mode == "estop"
    rig.start(at(4))
    feed(rig, proprio(at(4)), camera(at(4)), arrival=at(4))
    assert rig.tick(at(4)).mode == "estop"
    feed(rig, EStop(NAN, False), proprio(at(5)), arrival=at(5))  # a garbled reset releases nothing
    assert rig.tick(at(5)).mode == "estop" and rig.counters["rejected_nonfinite"] == 1
    feed(rig, EStop(at(6), False), proprio(at(6)), camera(at(6)), arrival=at(6))
    command = rig.tick(at(6))
    assert command.mode == "run" and command.velocity == pytest.approx((0.1, 0.0, -0.04))


def test_an_estop_engages_whatever_its_stamp():
    rig, _, _ = scripted()
    ready(rig, 0)
    feed(rig, EStop(NAN, True), proprio(at(1)), arrival=at(1))
    assert rig.tick(at(1)).mode == "estop" and rig.counters["estops"] == 1


def test_a_nonfinite_policy_command_is_replaced_by_zero():
    rig, _, controller = scripted()
    controller.velocity = np.array([NAN, 0.0, 0.0])
    assert ready(rig).velocity == (0.0, 0.0, 0.0)
    assert rig.counters["nonfinite_commands"] == 1


def test_a_tick_computing_longer_than_a_period_is_an_overrun():
    rig, _, controller = scripted(clock_scale=50.0)  # at ×50, a 3 ms tick takes 0.15 s of rig time
    target = controller.target

    def slow(state, obs):
        time.sleep(0.003)
        return target(state, obs)

    controller.target = slow
    ready(rig, 0)
    assert rig.counters["overruns"] == 1 and rig.counters["skipped_steps"] == 0


def test_every_counter_is_documented_and_starts_at_zero():
    rig, _, _ = scripted()
    assert set(rig.counters) == set(COUNTERS) and not any(rig.counters.values())


def test_default_staleness_thresholds_rarely_trigger_on_the_simulated_channels():
    """The ages of the newest packet over whole 300-step channel realisations (an upper bound: episodes end at the
    seating) of 2000 tuning episodes of L5 and of Table IV's hardest channel."""
    from swingrl.episodes import BENCHMARK_SEED, TUNING
    from swingrl.sim import scenario

    cfg = SupervisorConfig()
    for level, hold_share in (("L5", 0.0), ("L5:injected_loss=0.5", 0.005)):
        oldest = []
        for episode in TUNING.indices(2000):
            capture = scenario.sample(level, episode, BENCHMARK_SEED).channel_draws.capture
            step = np.arange(len(capture))
            oldest.append(float(np.max(at(step) - at(capture))))  # the age as the runtime computes it (s)
        oldest = np.array(oldest)
        held = float(np.mean(oldest > cfg.hold_after))
        print(f"{level}: newest packet > 1 s old in {np.mean(oldest > 1.0 + 1e-9):.1%} of the episodes, "
              f"> hold_after {cfg.hold_after} s in {held:.2%}, at most {oldest.max():.1f} s")
        assert held <= hold_share and not np.any(oldest > cfg.stop_after)
        assert math.isclose(oldest.max(), round(oldest.max() / DT) * DT)


# ---------------------------------------------------------------------------------------------- nothing trusted
def test_an_estop_release_stamped_before_the_engagement_or_from_the_future_does_not_release():
    rig, _, _ = scripted()
    ready(rig, 0)
    feed(rig, EStop(at(1), True), proprio(at(1)), arrival=at(1))
    assert rig.tick(at(1)).mode == "estop"
    feed(rig, EStop(at(0.5), False), EStop(at(1), False), EStop(at(50), False), proprio(at(2)), arrival=at(2))
    assert rig.tick(at(2)).mode == "estop"  # replayed / reordered / forged-ahead releases
    assert rig.counters["stale_releases"] == 2 and rig.counters["dropped_future"] == 1
    feed(rig, EStop(at(2.5), False), proprio(at(3)), camera(at(3)), arrival=at(3))
    assert rig.tick(at(3)).mode == "run"


def test_a_nonfinite_policy_proposal_latches_fault_until_the_next_start():
    rig, _, controller = scripted()
    ready(rig, 0)
    controller.velocity = np.array([NAN, 0.0, 0.0])
    feed(rig, proprio(at(1)), camera(at(1)), arrival=at(1))
    assert rig.tick(at(1)) .mode == "fault"
    controller.velocity = np.array([0.1, 0.0, -0.04])  # a healthy proposal again: still fault, latched
    feed(rig, proprio(at(2)), camera(at(2)), arrival=at(2))
    command = rig.tick(at(2))
    assert command.mode == "fault" and command.velocity == (0.0, 0.0, 0.0)
    assert rig.counters["nonfinite_commands"] == 1 and "non-finite" in rig.status()["fault"]
    rig.start(at(3))
    assert ready(rig, 3).mode == "run"


@pytest.mark.parametrize("packet, counter", [
    (camera(at(0), x=1e6), "rejected_absurd"),  # the first packet of a trial, an absurd offset
    (camera(at(0), x=1.5), "rejected_implausible"),  # 1.5 m from an end effector on 0.5 m cables
    (camera(at(0), height=1.0), "rejected_implausible"),  # the payload above the plate
    (camera(at(0), height=-0.5), "rejected_implausible"),  # lower than taut cables can hold it
])
def test_the_first_camera_packet_must_show_a_payload_hanging_from_the_end_effector(packet, counter):
    rig, recorder, _ = scripted()
    feed(rig, proprio(at(0)), CONTEXT, packet, arrival=at(0))
    assert rig.tick(at(0)).mode == "wait" and rig.counters[counter] == 1 and not recorder.seen
    assert ready(rig, 1).mode == "run"  # a plausible packet then starts the trial


@pytest.mark.parametrize("bad, counter", [
    (proprio(at(1), x=1e308), "rejected_absurd"),
    (proprio(at(1), x=3.0), "rejected_implausible"),  # far outside the box widened by 0.5 m
    (proprio(at(1), v=(5.0, 0.0, 0.0)), "rejected_implausible"),  # faster than the robot can move
    (proprio(at(1), x=0.3), "rejected_implausible"),  # 0.3 m from the last measurement within 0.1 s
])
def test_implausible_proprioception_is_rejected_and_a_stale_one_stops(bad, counter):
    rig, recorder, _ = scripted()
    ready(rig, 0)
    feed(rig, bad, camera(at(1)), arrival=at(1))
    command = rig.tick(at(1))
    assert rig.counters[counter] == 1 and all(np.isfinite(command.velocity))
    assert recorder.seen[-1]["proprio"][0] == 0.0  # the estimator never saw it
    for step in (2, 3, 4):  # no valid proprio since step 0: stale after proprio_stale_after (0.3 s)
        feed(rig, bad, camera(at(step)), arrival=at(step))
        command = rig.tick(at(step))
    assert command.mode == "stop" and command.velocity == (0.0, 0.0, 0.0)


def test_early_ticks_within_a_step_cannot_ramp_the_command_past_one_periods_change():
    rig, _, _ = scripted((0.3, 0.0, 0.0))
    assert ready(rig, 0).velocity[0] == pytest.approx(0.1)
    for k in range(1, 6):  # five more ticks within step 0
        command = rig.tick(at(0) + 0.008 * k)
        assert command.tick == 0 and command.velocity[0] == pytest.approx(0.1)
    feed(rig, proprio(at(1)), camera(at(1)), arrival=at(1))
    assert rig.tick(at(1)).velocity[0] == pytest.approx(0.2)  # the next step: one period's change


def test_a_flood_is_bounded_dropped_oldest_first_and_counted():
    rig, _, _ = scripted()
    ready(rig, 0)
    for k in range(20000):
        rig.on_message(camera(at(0.5) + 1e-6 * k), at(0.5))
    feed(rig, proprio(at(1)), EStop(at(0.6), True), arrival=at(1))
    began = time.perf_counter()
    command = rig.tick(at(1))
    spent = time.perf_counter() - began
    record = rig._last_record
    assert command.mode == "estop"  # the engagement is not lost in the flood
    assert len(record["inputs"]) <= 64 + 2 and rig.counters["dropped_overflow"] == 20000 - 64
    assert spent < 10.0  # bounded work (not a timing claim: unbounded work here took minutes)


def test_what_arrives_while_idle_is_discarded_but_an_estop_still_acts():
    rig, recorder, _ = scripted()
    ready(rig, 0)
    rig.end()
    feed(rig, proprio(at(1)), camera(at(1)), EStop(at(1), True), arrival=at(1))
    command = rig.tick(at(1))
    assert command.tick == -1 and command.mode == "estop" and command.velocity == (0.0, 0.0, 0.0)
    assert rig.counters["dropped_idle"] == 2
    feed(rig, EStop(at(1.5), False), camera(at(1.8)), arrival=at(1.8))
    rig.announce(at(1.9), since=at(1.85))  # a start is due: what came before it is discarded, e-stops aside …
    assert rig.counters["dropped_idle"] == 3
    feed(rig, proprio(at(2)), CONTEXT, camera(at(2)), arrival=at(1.95))
    assert rig.tick(at(1.95)).mode == "idle"  # the release acted; the rest waits for the trial
    rig.start(at(2))
    assert rig.tick(at(2)).mode == "run"  # … what came after it is the trial's
    assert recorder.seen[-1]["packet"][spaces.PAYLOAD_OFFSET][0] == 0.01


@pytest.mark.parametrize("field, value", [
    ("max_speed", (NAN, 0.3, 0.15)), ("max_speed", (100.0, 0.3, 0.15)), ("max_accel", (1.0, INF, 0.5)),
    ("workspace_min", (-1e9, -0.6, 0.0)), ("workspace_max", (0.6, NAN, 2.0)), ("max_clock_jump", NAN),
    ("max_payload_speed", INF), ("stop_after", NAN), ("hold_after", NAN), ("proprio_stale_after", 5.0),
    ("max_speed", ("0.3", 0.3, 0.15)), ("max_speed", (True, 0.3, 0.15)),
])
def test_no_setting_can_switch_a_rule_off(field, value):
    with pytest.raises(ValueError, match=field.split("_")[0]):
        SupervisorConfig(**{field: value})


def test_a_superseded_command_is_where_the_next_ramp_starts():
    """The middleware replaced an expired command by zero: the rig executes zero, so the next command ramps from
    zero, not from the command that never left."""
    rig, _, _ = scripted((0.3, 0.0, 0.0))
    ready(rig, 0)
    feed(rig, proprio(at(1)), camera(at(1)), arrival=at(1))
    assert rig.tick(at(1)).velocity[0] == pytest.approx(0.2)
    rig.supersede(Command(at(1.5), 1, (0.0, 0.0, 0.0), "stop", at(1.8)))
    feed(rig, proprio(at(2)), camera(at(2)), arrival=at(2))
    assert rig.tick(at(2)).velocity[0] == pytest.approx(0.1)


def test_a_dead_camera_pipeline_stops_at_once_while_its_lost_frames_are_bridged():
    """Frames lost while the pipeline still beats are bridged on the estimate (run, then hold at hold_after); a
    pipeline that stops beating stops the command within proprio_stale_after."""
    rig, _, _ = scripted()
    feed(rig, proprio(at(0)), CONTEXT, camera(at(0)), CameraAlive(at(0)), arrival=at(0))
    assert rig.tick(at(0)).mode == "run"
    for step in range(1, 6):  # frames lost, the cameras alive
        feed(rig, proprio(at(step)), CameraAlive(at(step)), arrival=at(step))
        assert rig.tick(at(step)).mode == "run"
    modes = []
    for step in range(6, 10):  # no heartbeat any more
        feed(rig, proprio(at(step)), arrival=at(step))
        modes.append(rig.tick(at(step)).mode)
    assert modes[:2] == ["run", "run"] and modes[-1] == "stop"  # stopped by 0.4 s after the last beat
    assert rig.tick(at(10)).velocity == (0.0, 0.0, 0.0)
