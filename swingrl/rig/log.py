"""The MCAP log of a rig run: every input and every tick, readable by Foxglove and by ``swingrl rig replay``.

Messages are JSON with a JSON-Schema per channel (Foxglove shows and plots them as they are). Channels:

=============================================== ==============================================================
``/proprio`` ``/camera`` ``/context`` ``/estop`` each input as received: its fields, ``arrival`` (rig time) and
                                                ``outcome`` ("used", or the supervisor counter that refused it);
                                                log time = arrival
``/command``                                    each command sent (:class:`~swingrl.rig.messages.Command`)
``/tick``                                       each tick (:meth:`swingrl.rig.runtime.RigController.tick`): the
                                                inputs handled, ages, ŝ, u_base, a_base, residual, the policy's
                                                proposal, supervisor mode and counters, the final command, timings;
                                                log time = the tick's time
=============================================== ==============================================================

A /tick record alone holds all a replay needs (the inputs with their arrival order, the tick times); the input
channels are the same messages laid out per kind for a viewer. Rig times go into MCAP's log time as nanoseconds
(clamped at 0); the exact float seconds are in the messages. JSON has no NaN or infinity, so non-finite numbers
(a rig that sent them: the supervisor rejects them) are written as the strings "NaN", "Infinity" and "-Infinity"
and read back as floats. Metadata ``swingrl.controller`` holds the supervisor and runtime configs and the clock
scale; ``swingrl.agent`` says how the agent was made (``bundle``, or ``method``, ``level``, ``checkpoint``);
``swingrl.bundle_sha256`` holds the SHA-256 of every file of the bundle the controller was loaded from (file
name -> hex), so a log names exactly what ran.

A controller killed mid-run (``kill -9``, a power cut) leaves a log without its footer and summary. So that such a
log still holds the run up to the kill, messages go into small chunks (``CHUNK_BYTES``: about a second of ticks)
handed to the operating system as each is written (nothing waits in this process's buffer), and :func:`read_log`
reads the file front to back, keeping every complete record before the cut and saying that the log was cut
(``LoggedRun.truncated``).
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field, fields
from pathlib import Path

from swingrl.rig.config import RuntimeConfig, SupervisorConfig
from swingrl.runfiles import jsonable
from swingrl.rig.messages import MESSAGES

INPUT_TOPICS = {kind: f"/{kind}" for kind in ("proprio", "camera", "camera_alive", "context", "estop")}
COMMAND_TOPIC, TICK_TOPIC = "/command", "/tick"
CONTROLLER_METADATA, AGENT_METADATA = "swingrl.controller", "swingrl.agent"
BUNDLE_METADATA = "swingrl.bundle_sha256"
CHUNK_BYTES = 32 * 1024  # uncompressed bytes per MCAP chunk: ~9 ticks of ~3.5 kB, so a kill loses about 1 s of them
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
_NUMBER = {"type": ["number", "string"], "description": "non-finite values as the strings NaN, Infinity, -Infinity"}
_VECTOR = {"type": ["array", "null"], "items": _NUMBER}


def _field_schema(annotation: str) -> dict:
    if annotation in ("Vector2", "Vector3"):
        size = 2 if annotation == "Vector2" else 3
        return {"type": "array", "items": _NUMBER, "minItems": size, "maxItems": size}
    return {"float": _NUMBER, "int": {"type": "integer"}, "bool": {"type": "boolean"},
            "str": {"type": "string"}}[annotation]


def _message_schema(kind: str, extra: dict) -> dict:
    cls = MESSAGES[kind]
    properties = {f.name: _field_schema(str(f.type)) for f in fields(cls)}
    return {"title": f"swingrl.rig.{cls.__name__}", "type": "object", "properties": {**properties, **extra}}


_TICK_SCHEMA = {
    "title": "swingrl.rig.Tick", "type": "object",
    "properties": {
        "trial": {"type": "integer"}, "start": {**_NUMBER, "type": ["number", "string", "null"]},
        "tick": {"type": "integer"}, "time": _NUMBER,
        "mode": {"type": "string"},
        "inputs": {"type": "array", "items": {"type": "object", "properties": {
            "kind": {"type": "string"}, "arrival": _NUMBER, "outcome": {"type": "string"},
            "message": {"type": "object"}}}},
        "skipped_steps": {"type": "integer"}, "early": {"type": "boolean"},
        "camera_age": {"type": ["number", "null"]}, "proprio_age": {"type": ["number", "null"]},
        "observation_age": {"type": ["integer", "null"]}, "capture_stamp": {"type": ["number", "null"]},
        "state_estimate": _VECTOR, "target": _VECTOR, "base_action": _VECTOR, "residual": _VECTOR,
        "proposal": _VECTOR, "command": _VECTOR,
        "counters": {"type": "object", "additionalProperties": {"type": "integer"}},
        "compute_time": {"type": "number"}, "lateness": {"type": "number"},
    },
}


def _restored(value):
    if isinstance(value, str):
        return _NONFINITE.get(value, value)
    if isinstance(value, dict):
        return {k: _restored(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_restored(v) for v in value]
    return value


def _nanoseconds(t) -> int:
    return max(round(t * 1e9), 0) if isinstance(t, float) and math.isfinite(t) else 0


class _Flushed:
    """A file each of whose writes reaches the operating system at once, so a kill of this process keeps it."""

    def __init__(self, file):
        self._file = file

    def write(self, data) -> int:
        written = self._file.write(data)
        self._file.flush()
        return written

    def tell(self) -> int:
        return self._file.tell()


class TickLog:
    """An MCAP file being written: ``with TickLog(path, agent={"bundle": dir}) as log: RigController(…, log=log)``.

    ``agent``: how the controller's agent was made, for a replay (``bundle``, or ``method``, ``level``,
    ``checkpoint``); ``bundle_sha256``: the bundle's files and their SHA-256 (``Bundle.digests``). Write from the
    control thread only (the controller does)."""

    def __init__(self, path: str | Path, agent: dict[str, str] | None = None,
                 bundle_sha256: dict[str, str] | None = None):
        from mcap.writer import Writer

        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"log {self.path} is a directory, not a file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(_Flushed(self._file), chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library="swingrl")
        self._channels = {}
        for kind, topic in INPUT_TOPICS.items():
            self._channels[topic] = self._channel(topic, _message_schema(kind, {"arrival": _NUMBER,
                                                                                "outcome": {"type": "string"}}))
        self._channels[COMMAND_TOPIC] = self._channel(COMMAND_TOPIC, _message_schema("command", {}))
        self._channels[TICK_TOPIC] = self._channel(TICK_TOPIC, _TICK_SCHEMA)
        self._sequence = 0
        if agent:
            self._writer.add_metadata(AGENT_METADATA, {str(k): str(v) for k, v in agent.items()})
        if bundle_sha256:
            self._writer.add_metadata(BUNDLE_METADATA, {str(k): str(v) for k, v in bundle_sha256.items()})

    def _channel(self, topic: str, schema: dict) -> int:
        schema_id = self._writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        return self._writer.register_channel(topic, "json", schema_id)

    def _write(self, topic: str, message: dict, log_time: float, publish_time: float | None = None) -> None:
        self._sequence += 1
        data = json.dumps(jsonable(message, nonfinite_as_strings=True), allow_nan=False).encode()
        stamp = _nanoseconds(log_time)
        self._writer.add_message(self._channels[topic], stamp, data,
                                 _nanoseconds(publish_time) if publish_time is not None else stamp, self._sequence)

    def write_config(self, supervisor: SupervisorConfig, runtime: RuntimeConfig, clock_scale: float) -> None:
        self._writer.add_metadata(CONTROLLER_METADATA, {"supervisor": json.dumps(supervisor.to_dict()),
                                                        "runtime": json.dumps(runtime.to_dict()),
                                                        "clock_scale": repr(float(clock_scale))})

    def write_tick(self, record: dict) -> None:
        """One tick's record, its inputs on their kind's channels and its command on /command."""
        for item in record["inputs"]:
            message = item["message"]
            stamp = message.get("stamp", message.get("capture_stamp"))
            self._write(INPUT_TOPICS[item["kind"]], {**message, "arrival": item["arrival"], "outcome": item["outcome"]},
                        item["arrival"], stamp)
        self._write(COMMAND_TOPIC, {"stamp": record["time"], "tick": record["tick"], "velocity": record["command"],
                                    "mode": record["mode"]}, record["time"])
        self._write(TICK_TOPIC, record, record["time"])

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> "TickLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class LoggedRun:
    """What a log holds: the controller's configs, how its agent was made, and every tick record in order."""

    supervisor: SupervisorConfig
    runtime: RuntimeConfig
    clock_scale: float
    agent: dict[str, str]
    ticks: list[dict]
    bundle_sha256: dict[str, str] = field(default_factory=dict)  # file name -> SHA-256 of the bundle that ran
    truncated: bool = False  # the file ends without its footer (the writer was killed): the ticks up to the cut


def _records(path: Path) -> tuple[dict[str, dict[str, str]], list[tuple[int, dict]], bool]:
    """The metadata and the /tick messages (sequence, record) of an MCAP file read front to back, and whether the
    file was cut: without its footer, every record before the first one the cut runs through."""
    import zstandard
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Header, Message, Metadata
    from mcap.stream_reader import StreamReader

    metadata, ticks, topics, started = {}, [], {}, False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                started = started or isinstance(record, Header)
                if isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message) and topics.get(record.channel_id) == TICK_TOPIC:
                    ticks.append((record.sequence, json.loads(record.data)))
                elif isinstance(record, Footer):
                    return metadata, ticks, False
        except (McapError, struct.error, ValueError, EOFError, zstandard.ZstdError) as err:
            if not started:  # not an MCAP file at all (or cut inside its first record)
                raise ValueError(f"{path} is not a readable MCAP log: {err}") from None
    return metadata, ticks, True


def read_log(path: str | Path) -> LoggedRun:
    """The run in an MCAP log written by :class:`TickLog`; a missing file is FileNotFoundError, anything else that
    is not such a log a ValueError. A log cut by a kill gives its complete records, with ``truncated`` set."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"log {path} does not exist")
    try:
        metadata, ticks, truncated = _records(path)
    except OSError as err:
        raise ValueError(f"{path} is not a readable MCAP log: {err}") from None
    if CONTROLLER_METADATA not in metadata:
        raise ValueError(f"{path} is not a swingrl rig log (no {CONTROLLER_METADATA} metadata)")
    controller = metadata[CONTROLLER_METADATA]
    try:
        supervisor = SupervisorConfig.from_dict(json.loads(controller["supervisor"]))
        runtime = RuntimeConfig.from_dict(json.loads(controller["runtime"]))
        clock_scale = float(controller["clock_scale"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: damaged {CONTROLLER_METADATA} metadata: {err}") from None
    return LoggedRun(supervisor, runtime, clock_scale, metadata.get(AGENT_METADATA, {}),
                     [_restored(record) for _, record in sorted(ticks, key=lambda item: item[0])],
                     metadata.get(BUNDLE_METADATA, {}), truncated)

