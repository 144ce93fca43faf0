"""The MCAP tick log and `swingrl rig replay`: a replay reproduces the live commands, a tampered log is reported,
the file is what Foxglove reads (JSON messages, JSON-Schema channels, no NaN tokens)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import tyro
from rig_helpers import START, SimulatedRig, at, camera, scripted

from swingrl.agents.methods import make_agent
from swingrl.rig.log import INPUT_TOPICS, TICK_TOPIC, TickLog, read_log
from swingrl.rig.messages import EStop
from swingrl.rig.replay import ReplayConfig, main, replay
from swingrl.rig.runtime import RigController

STEPS = 50


def live_run(path) -> list:
    """The prior on an L5 episode through the runtime, logged, with trouble on the way: a NaN packet, a resent
    packet, a skipped tick (the rig executes the previous command for a period), an early tick and an e-stop."""
    sim = SimulatedRig("L5", episode=10000)
    commands = []
    with TickLog(path, agent={"method": "prior", "level": "L5"}) as log:
        rig = RigController(lambda: make_agent("prior", "L5"), log=log)
        rig.start(START)
        velocity = (0.0, 0.0, 0.0)
        while sim.t < STEPS:
            now = at(sim.t)
            for message in sim.messages():
                rig.on_message(message, now)
            if sim.t == 10:
                rig.on_message(replace(camera(now), swing_offset=(float("nan"), 0.0)), now)
            if sim.t == 20:
                rig.on_message(camera(at(sim.capture)), now + 0.001)
            if sim.t == 30:
                rig.on_message(EStop(now, True), now)
            if sim.t == 33:
                rig.on_message(EStop(now, False), now)
            if sim.t != 25:  # no tick at step 25
                velocity = rig.tick(now + (0.03 if sim.t == 26 else 0.0)).velocity
                commands.append(velocity)
            if sim.t == 40:
                commands.append(rig.tick(now + 0.04).velocity)  # a second tick within the step
            sim.step(velocity)
    c = rig.counters
    assert (c["rejected_nonfinite"], c["skipped_steps"], c["early_ticks"], c["estops"]) == (1, 1, 1, 1)
    assert c["duplicates"] + c["dropped_old"] == 1
    return commands


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "run.mcap"
    return path, live_run(path)


def test_replay_reproduces_every_live_command(logged, capsys):
    path, commands = logged
    run = read_log(path)
    assert [tuple(r["command"]) for r in run.ticks] == commands
    assert replay(run, lambda: make_agent("prior", "L5")) == []
    assert main(ReplayConfig(log=path)) == 0  # the agent named in the log
    assert capsys.readouterr().out.strip() == f"{path}: all {len(commands)} ticks reproduce the logged commands"


def test_a_tampered_command_is_reported_with_its_tick(logged, tmp_path, capsys):
    path, _ = logged
    tampered = tmp_path / "tampered.mcap"
    _rewrite(path, tampered, tick=17)
    assert main(ReplayConfig(log=tampered, method="prior", level="L5")) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{tampered}: 1 of {len(read_log(path).ticks)} ticks differ from the logged commands"
    assert len(out) == 2 and out[1].strip().startswith("trial 1 tick 17 (t = 11.700 s): logged (+0.123000")


def _rewrite(source, target, tick: int) -> None:
    """A copy of an MCAP log with the x command of one tick changed (in /tick, where a replay compares)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as f, open(target, "wb") as out:
        reader, writer = make_reader(f), Writer(out)
        writer.start()
        schemas, channels = {}, {}
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, dict(m.metadata))
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            data = message.data
            if channel.topic == TICK_TOPIC and json.loads(data)["tick"] == tick:
                record = json.loads(data)
                record["command"][0] = 0.123
                data = json.dumps(record).encode()
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time, message.sequence)
        writer.finish()


def test_the_log_is_json_with_json_schema_channels_and_keeps_nonfinite_values(logged):
    from mcap.reader import make_reader

    path, _ = logged
    topics = {}

    def strict(token):
        raise AssertionError(f"{token} is not JSON")

    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            json.loads(schema.data)
            topics.setdefault(channel.topic, []).append(json.loads(message.data, parse_constant=strict))
    assert set(topics) == {*INPUT_TOPICS.values(), "/command", TICK_TOPIC}
    rejected = [m for m in topics["/camera"] if m["outcome"] == "rejected_nonfinite"]
    assert len(rejected) == 1 and rejected[0]["swing_offset"][0] == "NaN"
    assert len(topics["/command"]) == len(topics[TICK_TOPIC]) == STEPS  # one tick skipped, one extra
    item = next(i for r in read_log(path).ticks for i in r["inputs"] if i["outcome"] == "rejected_nonfinite")
    assert np.isnan(item["message"]["swing_offset"][0])
    tick = topics[TICK_TOPIC][35]
    assert {"state_estimate", "target", "base_action", "residual", "proposal", "command", "counters",
            "compute_time", "camera_age", "observation_age", "mode", "inputs"} <= set(tick)


def test_replay_plots_a_trial(logged, tmp_path):
    path, _ = logged
    png = tmp_path / "trial.png"
    assert main(ReplayConfig(log=path, plot=png)) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="not 7"):
        main(ReplayConfig(log=path, plot=png, trial=7))


def test_swingrl_rig_replay_takes_the_log_as_its_positional_argument(logged, tmp_path, capsys):
    from swingrl.cli import main as cli

    path, _ = logged
    cfg = tyro.cli(ReplayConfig, args=["run.mcap", "--plot", "out.png"])
    assert str(cfg.log) == "run.mcap" and cfg.out == cfg.plot
    assert cli(["rig", "replay", str(path)]) == 0
    assert "reproduce the logged commands" in capsys.readouterr().out
    (tmp_path / "a_file").write_text("")
    assert cli(["rig", "replay", str(path), "--plot", str(tmp_path / "a_file" / "x.png")]) == 2
    assert capsys.readouterr().err.strip().endswith("which is a file")
    assert cli(["rig", "replay", str(tmp_path / "missing.mcap")]) == 2


def test_bad_logs_fail_in_one_line(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file")
    with pytest.raises(ValueError, match="not a readable MCAP log"):
        read_log(garbage)
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "missing.mcap")
    anonymous = tmp_path / "anonymous.mcap"
    with TickLog(anonymous) as log:
        rig, _, _ = scripted()
        rig.log = log
        rig.tick(at(0))
    with pytest.raises(ValueError, match="not a swingrl rig log"):
        read_log(anonymous)  # the controller was not given the log at construction: no configs in it
    with TickLog(anonymous) as log:
        RigController(lambda: make_agent("prior", "L5"), log=log).start(START)
    with pytest.raises(ValueError, match="names no controller"):
        main(ReplayConfig(log=anonymous))
