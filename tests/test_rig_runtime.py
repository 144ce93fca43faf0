"""The rig runtime on scripted message sequences: ages and their rounding, late, lost, duplicate, out-of-order and
future packets, clock jumps, late and early ticks, the start; and a simulated L5 episode through it."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from rig_helpers import CONTEXT, DT, START, SimulatedRig, at, camera, feed, proprio, ready, scripted

from swingrl import spaces
from swingrl.rig.messages import Command, EStop


def test_command_is_zero_until_a_packet_proprio_and_context_have_arrived():
    rig, recorder, _ = scripted()
    assert rig.tick(at(0)) == Command(at(0), 0, (0.0, 0.0, 0.0), "wait", at(0) + 0.3)
    feed(rig, proprio(at(1)), CONTEXT, arrival=at(1))
    assert rig.tick(at(1)).velocity == (0.0, 0.0, 0.0)
    feed(rig, camera(at(2)), arrival=at(2))
    command = rig.tick(at(2))
    assert command.mode == "run" and command.velocity == (0.1, 0.0, -0.04)
    assert recorder.resets == 1 and rig.status()["started"]


def test_age_is_the_tick_step_minus_the_capture_step_rounded_to_control_periods():
    rig, recorder, _ = scripted()
    ready(rig, 0)
    assert rig.step_of(at(2) + 0.049) == 2 and rig.step_of(at(2) + 0.051) == 3
    feed(rig, camera(at(3) - 0.14), proprio(at(3)), arrival=at(3))  # captured 0.14 s before the tick: 1 step old
    rig.tick(at(3))
    feed(rig, camera(at(4) - 0.16), proprio(at(4)), arrival=at(4))  # 0.16 s before the tick: 2 steps old
    rig.tick(at(4))
    assert recorder.ages[-2:] == [1, 2]
    assert [int(o["capture_step"][0]) for o in recorder.seen[-2:]] == [2, 2]
    assert rig.status()["observation_age"] == 2


def test_lost_packets_age_the_newest_one_step_per_tick_and_a_late_one_arrives_with_its_age():
    rig, recorder, _ = scripted()
    ready(rig, 0)
    for step in (1, 2, 3):  # frames 1-3 lost
        feed(rig, proprio(at(step)), arrival=at(step))
        rig.tick(at(step))
    feed(rig, camera(at(2)), proprio(at(4)), arrival=at(4))  # frame 2, delivered late
    rig.tick(at(4))
    assert recorder.ages == [0, 1, 2, 3, 2]
    assert rig.counters["packets_used"] == 2 and rig.counters["dropped_old"] == 0


def test_duplicate_out_of_order_future_and_pre_start_packets_are_dropped_and_counted():
    rig, recorder, _ = scripted()
    ready(rig, 0)
    feed(rig, camera(at(3)), proprio(at(3)), arrival=at(3))
    rig.tick(at(3))
    feed(rig, camera(at(3), x=0.02), arrival=at(4))  # same capture stamp: a duplicate
    feed(rig, camera(at(2)), arrival=at(4))  # older than the newest used: out of order
    feed(rig, camera(at(4) + 0.05), arrival=at(4))  # captured after the tick reading it: from the future
    feed(rig, camera(START - 0.2), arrival=at(4))  # captured before the trial
    feed(rig, proprio(at(4)), arrival=at(4))
    command = rig.tick(at(4))
    c = rig.counters
    assert (c["duplicates"], c["dropped_old"], c["dropped_future"], c["packets_used"]) == (1, 2, 1, 2)
    assert recorder.ages[-1] == 1  # still the packet of step 3
    assert recorder.seen[-1]["packet"][spaces.PAYLOAD_OFFSET][0] == 0.01  # not the duplicate's content
    assert command.mode == "run"
    outcomes = [i["outcome"] for i in rig._last_record["inputs"]]
    assert outcomes == ["duplicates", "dropped_old", "dropped_future", "dropped_old", "used"]


def test_future_proprio_is_dropped_and_proprio_out_of_order_joins_the_history():
    rig, recorder, _ = scripted()
    ready(rig, 0)
    feed(rig, proprio(at(1) + 0.05, x=0.5), proprio(at(1), x=0.02), arrival=at(1))
    rig.tick(at(1))
    assert rig.counters["dropped_future"] == 1
    assert recorder.seen[-1]["proprio"][spaces.PROPRIO_EE_OFFSET][0] == 0.02
    feed(rig, proprio(at(1.5), x=0.04), proprio(at(1), x=0.02), arrival=at(2))  # a resend: a duplicate
    rig.tick(at(2))
    assert rig.counters["duplicates"] == 1 and recorder.seen[-1]["proprio"][0] == 0.04


def test_packet_end_effector_entries_are_the_proprio_at_the_capture_instant_interpolated():
    rig, recorder, _ = scripted()
    feed(rig, proprio(at(0), x=0.10, v=(0.2, 0.0, 0.0)), proprio(at(1), x=0.12, v=(0.4, 0.0, -0.1)), CONTEXT,
         camera(at(0.5)), arrival=at(1))
    rig.tick(at(1))
    packet = recorder.seen[-1]["packet"]
    assert packet[spaces.EE_OFFSET] == pytest.approx([0.11, 0.0])
    assert packet[spaces.EE_VELOCITY] == pytest.approx([0.3, 0.0, -0.05])
    feed(rig, proprio(at(2), x=0.14), camera(at(2)), arrival=at(2))  # stamped at the capture: used as it is
    rig.tick(at(2))
    assert recorder.seen[-1]["packet"][spaces.EE_OFFSET][0] == 0.14


def test_packet_end_effector_entries_interpolate_with_the_nearer_proprio_weighing_more():
    """Captured a quarter of the way from one proprio message to the next: three quarters of the first."""
    rig, recorder, _ = scripted()
    feed(rig, proprio(at(0), x=0.10, v=(0.2, 0.0, 0.0)), proprio(at(1), x=0.14, v=(0.6, 0.0, 0.0)), CONTEXT,
         camera(at(0.25)), arrival=at(1))
    rig.tick(at(1))
    packet = recorder.seen[-1]["packet"]
    assert packet[spaces.EE_OFFSET][0] == pytest.approx(0.11) and packet[spaces.EE_VELOCITY][0] == pytest.approx(0.3)


def test_a_delayed_first_packet_starts_the_agent_at_its_capture_step_with_the_zero_commands_sent_meanwhile():
    rig, recorder, _ = scripted()
    feed(rig, proprio(at(0)), CONTEXT, arrival=at(0))
    rig.tick(at(0))
    feed(rig, proprio(at(1)), arrival=at(1))
    rig.tick(at(1))
    feed(rig, camera(at(0)), proprio(at(2)), arrival=at(2))  # frame 0, two periods late
    command = rig.tick(at(2))
    assert command.velocity == (0.1, 0.0, -0.04)
    assert recorder.steps == [0, 1, 2] and recorder.ages == [0, 1, 2]
    assert [c.tolist() for c in recorder.commands] == [[0, 0, 0], [0, 0, 0], [0.1, 0.0, -0.04]]


def test_a_late_tick_steps_the_skipped_periods_with_the_command_that_kept_executing():
    rig, recorder, controller = scripted()
    ready(rig, 0)
    controller.velocity = np.array([0.2, 0.0, -0.04])
    feed(rig, proprio(at(1)), camera(at(1)), arrival=at(1))
    rig.tick(at(1))
    controller.velocity = np.array([0.25, 0.0, -0.04])
    feed(rig, proprio(at(4)), camera(at(4) - 0.01), arrival=at(4) + 0.02)
    command = rig.tick(at(4) + 0.02)  # steps 2 and 3 had no tick
    assert command.tick == 4
    assert recorder.steps == [0, 1, 2, 3, 4]
    assert [c[0] for c in recorder.commands] == [0.1, 0.2, 0.2, 0.2, 0.25]
    assert rig.counters["skipped_steps"] == 2 and rig.counters["overruns"] == 1
    assert rig._last_record["skipped_steps"] == 2 and rig._last_record["lateness"] == pytest.approx(0.02)


def test_a_second_tick_within_a_step_does_not_step_the_agent_again():
    rig, recorder, controller = scripted()
    ready(rig, 0)
    feed(rig, proprio(at(1)), arrival=at(1))
    rig.tick(at(1))
    controller.velocity = np.array([0.0, 0.0, 0.0])  # the agent would now propose zero …
    command = rig.tick(at(1) + 0.03)  # … but it is not asked: the same step
    assert command.tick == 1 and command.velocity == (0.1, 0.0, -0.04)
    assert recorder.steps == [0, 1] and rig.counters["early_ticks"] == 1


@pytest.mark.parametrize("jump", [-0.05, 1.05])
def test_a_clock_jump_latches_a_zero_command_until_the_next_start(jump):
    rig, recorder, _ = scripted()
    ready(rig, 0)
    feed(rig, proprio(at(1)), camera(at(1)), arrival=at(1))
    rig.tick(at(1))
    command = rig.tick(at(1) + jump)
    assert command.mode == "fault" and command.velocity == (0.0, 0.0, 0.0)
    assert rig.counters["clock_jumps"] == 1 and "rig time went from" in rig.status()["fault"]
    feed(rig, proprio(at(12)), camera(at(12)), arrival=at(12))
    assert rig.tick(at(12) + 0.05).mode == "fault"  # an ordinary tick does not release it
    assert len(recorder.seen) == 2  # the agent is not stepped on a broken clock
    rig.start(at(13))
    feed(rig, proprio(at(13)), camera(at(13)), arrival=at(13))
    assert rig.tick(at(13)).mode == "run" and rig.counters["clock_jumps"] == 0


def test_on_message_is_safe_from_another_thread_while_ticking():
    rig, _, _ = scripted()
    ready(rig, 0)
    n, handled = 2000, 0

    def publish():
        for k in range(n):
            rig.on_message(proprio(at(0) - 1e-4 * k), at(0))

    thread = threading.Thread(target=publish)
    thread.start()
    step = 1
    while thread.is_alive() or step == 1:
        rig.tick(at(step))
        handled += len(rig._last_record["inputs"])
        step += 1
    thread.join()
    rig.tick(at(step))
    handled += len(rig._last_record["inputs"])
    assert handled + rig.counters["dropped_overflow"] == n  # each handled once or dropped by the bounded inbox, counted
    duplicates = rig.counters["duplicates"]  # the stamp of ready()'s proprio, unless the flood dropped it
    assert duplicates <= 1 and len(rig._proprio_stamps) == handled - duplicates + 1
    assert rig._proprio_stamps == sorted(rig._proprio_stamps)


def test_on_message_refuses_what_a_rig_does_not_send_and_an_idle_controller_commands_zero():
    rig, _, _ = scripted()
    with pytest.raises(ValueError, match="takes proprio, camera, camera_alive, context, estop"):
        rig.on_message(Command(0.0, 0, (0.0, 0.0, 0.0), "run", 0.3), 0.0)
    fresh, _, _ = scripted()
    fresh.end()
    feed(fresh, proprio(1.0), CONTEXT, camera(1.0), arrival=1.0)
    assert fresh.tick(1.0) == Command(1.0, -1, (0.0, 0.0, 0.0), "idle", 1.3)
    assert fresh.counters["dropped_idle"] == 3 and not fresh.status()["started"]
    with pytest.raises(ValueError, match="finite"):
        rig.tick(float("nan"))


def test_status_is_json_and_names_mode_ages_counters_and_the_last_command():
    rig, _, _ = scripted()
    ready(rig, 0)
    feed(rig, EStop(at(1), True), proprio(at(1)), arrival=at(1))
    rig.tick(at(1))
    status = json.loads(json.dumps(rig.status()))
    assert status["mode"] == "estop" and status["estop"] and status["counters"]["estops"] == 1
    assert status["command"]["velocity"] == [0.0, 0.0, 0.0] and status["camera_age"] == pytest.approx(DT)


def test_runtime_commands_equal_the_in_process_agent_on_an_l5_episode():
    """Messages exactly as HoistEnv's channel delivers them: the supervisor changes nothing, every command equals the
    in-process agent's bit for bit (so trials through the wire are the paper's)."""
    from swingrl.agents.methods import make_agent
    from swingrl.rig.runtime import RigController

    sim = SimulatedRig("L5", episode=10001)
    agent = make_agent("swingrl", "L5")
    agent.reset(sim.obs)
    rig = RigController(lambda: make_agent("swingrl", "L5"))
    rig.start(START)
    modes = set()
    while sim.t < 60 and not sim.done:
        for message in sim.messages():
            rig.on_message(message, at(sim.t))
        command = rig.tick(at(sim.t))
        action = agent.act(sim.obs)
        np.testing.assert_array_equal(command.velocity, action, err_msg=f"step {sim.t}")
        modes.add(command.mode)
        sim.step(action)
    assert sim.t == 60 and modes == {"run"}
    c = rig.counters
    assert c["packets_used"] >= 50 and c["ticks"] == 60
    assert sum(v for k, v in c.items() if k not in ("ticks", "packets_used")) == 0, c
