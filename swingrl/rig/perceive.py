"""`swingrl rig perceive`: the plate cameras' pixels to the controller's ``camera`` packets, as its own process.

Each *frame set* (one image per calibrated camera, captured together) goes through the same steps as the
simulated channel's: the payload's tags found by OpenCV's AprilTag detector (``sim.tag_detection``, corners
undistorted with the calibration), the pose by PnP fused over the cameras (``sim.cameras.estimate_pose``), and
the packet's camera rows from the pose and the end effector's position at the capture instant
(``sim.camera_channel.CameraRows``; the position from the rig's ``proprio``, interpolated to the capture stamp
or carried forward by its velocity over at most ``MAX_PROPRIO_GAP``). It publishes:

* ``camera_alive`` for every frame set it processed, seen or not (a dead pipeline stops beating: the supervisor
  stops the robot, where a lost frame is bridged by the world model);
* ``camera`` (stamped with the capture time) for every frame set with a pose.

Sources (``--source``, one per camera in calibration order, or ``sim`` for all):

* ``device:N`` — an OpenCV capture device (``/dev/videoN``); ``file:PATH`` — a video file or an image sequence
  (``frame_%04d.png``), read at ``--fps``. The images of a set are grabbed one after another, then decoded
  (OpenCV's way of taking several cameras at nearly one instant); the set's stamp is the rig clock at the grab.
* ``sim`` — the images ``swingrl rig sim --cameras`` publishes (``swingrl.rig.images``), with their capture
  stamps. A set is processed when every camera's image of one stamp is in, or ``--gather`` wall seconds after
  its first image (a camera that sent nothing is missing from it).

Nothing from a camera is trusted: a camera that does not open, a frame that does not decode (or has the wrong
size), a camera that stops delivering, an image of an unknown camera or an old stamp, a pose that is not
finite or lies off the plate's reach: each is one line on stderr the first time, a count in the summary, and a
record in ``--log`` (JSON lines, one per frame set); never a crash. A calibration file that does not parse is
the one error that stops the start (one line, exit status 2). On exit (``--duration``, ``--frames``, SIGINT or
SIGTERM) the summary goes to stdout as one JSON line.
"""

from __future__ import annotations

import bisect
import collections
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np

from swingrl import spaces
from swingrl.options import MaybeFloat, MaybeInt, MaybePath, shown_default
from swingrl.rig import messages
from swingrl.rig.calibration import load_calibration
from swingrl.rig.config import RigClock
from swingrl.rig.images import decode_image
from swingrl.rig.transport import DEFAULT_ENDPOINT, DEFAULT_RIG, Link, decode_as
from swingrl.sim import cameras as cam
from swingrl.sim.camera_channel import MAX_RATE_GAP, CameraRows
from swingrl.sim.config import EnvConfig

CONTROL_DT = EnvConfig().control_dt  # s: the controller's period; a rate is differenced over MAX_RATE_GAP of them
MAX_PROPRIO_GAP = 0.2  # s: the end effector's position is carried forward by its velocity at most this far
MAX_REACH = 3.0  # m: a pose farther from the plate than this is a misdetection, not the payload
PROPRIO_HISTORY = 256
_MISSING = object()  # a camera without a frame in a set
STALL_FRAMES = 10  # a capture camera that failed this many frame sets in a row is reported as stopped


@dataclass(frozen=True)
class PerceiveConfig:
    calibration: Path = Path("calibration.yaml")
    """The cameras' calibration (intrinsics, distortion, pose on the plate): see `swingrl cameras calibration`."""
    source: tuple[str, ...] = ("sim",)
    """Where frames come from: `sim` (the images `swingrl rig sim --cameras` publishes), or one of `device:N` or
    `file:PATH` per calibrated camera, in the calibration's order."""
    rig: str = DEFAULT_RIG
    """Rig name: messages travel under swingrl/<rig>/…"""
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Zenoh endpoints to connect to (the controller's --listen; with `sim`, the simulated rig's --listen too)."""
    listen: Annotated[tuple[str, ...], shown_default("none")] = ()
    """Zenoh endpoints to listen on."""
    epoch: MaybeFloat = None
    """The rig clock's epoch, a time.monotonic() reading all processes are given (default: now)."""
    time_scale: float = 1.0
    """Rig seconds per wall second (the controller and the rig must be given the same)."""
    fps: float = 10.0
    """Frame sets per second (rig time) from capture devices and files."""
    gather: float = 0.05
    """Wall seconds a `sim` frame set waits for its other cameras after its first image."""
    duration: MaybeFloat = None
    """Stop after this many wall seconds (default: run until SIGINT or SIGTERM)."""
    frames: MaybeInt = None
    """Stop after this many frame sets (default: no limit)."""
    log: MaybePath = None
    """Write one JSON line per frame set (its stamp, tags per camera, loss and why, processing time) here."""
    zenoh_config: MaybePath = None
    """A Zenoh JSON5 config (TLS, access control: `swingrl rig secure`, role camera)."""
    insecure: bool = False
    """Allow an endpoint off loopback without TLS (anyone who reaches it is obeyed)."""


@dataclass
class Counters:
    """What the process saw (the summary's counts)."""

    frame_sets: int = 0
    packets: int = 0
    lost: collections.Counter = field(default_factory=collections.Counter)  # why a processed set had no packet
    cameras: dict = field(default_factory=dict)  # camera -> Counter of frames, missing, corrupt
    rejected: collections.Counter = field(default_factory=collections.Counter)  # inputs refused before a set
    work_ms: list = field(default_factory=list)

    def camera(self, k: int) -> collections.Counter:
        return self.cameras.setdefault(k, collections.Counter())

    def summary(self) -> dict:
        work = np.asarray(self.work_ms) if self.work_ms else np.zeros(1)
        return {"frame_sets": self.frame_sets, "packets": self.packets, "lost": dict(self.lost),
                "cameras": {str(k): dict(v) for k, v in sorted(self.cameras.items())},
                "rejected": dict(self.rejected),
                "work_ms": {"p50": round(float(np.percentile(work, 50)), 3),
                            "p99": round(float(np.percentile(work, 99)), 3)}}


class Reporter:
    """One line on stderr the first time each kind of fault happens; every occurrence counted by the caller."""

    def __init__(self, stream=sys.stderr):
        self._said: set = set()
        self._stream = stream

    def once(self, key, line: str) -> None:
        if key not in self._said:
            self._said.add(key)
            print(f"swingrl rig perceive: {line}", file=self._stream, flush=True)


class RobotState:
    """The end effector's recent positions from ``proprio`` (filled on the transport's thread)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._stamps: list[float] = []
        self._states: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, message: messages.Proprio) -> bool:
        if not messages.finite(message):
            return False
        with self._lock:
            k = bisect.bisect_right(self._stamps, message.stamp)
            self._stamps.insert(k, message.stamp)
            self._states.insert(k, (np.array(message.ee_position), np.array(message.ee_velocity)))
            if len(self._stamps) > PROPRIO_HISTORY:
                del self._stamps[0], self._states[0]
        return True

    def position_at(self, stamp: float) -> np.ndarray | None:
        """The end effector at rig time ``stamp``: interpolated between two measurements around it, or the newest
        before it carried forward by its velocity (at most ``MAX_PROPRIO_GAP``); None without either."""
        with self._lock:
            k = bisect.bisect_left(self._stamps, stamp)
            if k < len(self._stamps) and abs(self._stamps[k] - stamp) < 1e-9:
                return self._states[k][0].copy()
            if 0 < k < len(self._stamps) and self._stamps[k] - self._stamps[k - 1] <= MAX_PROPRIO_GAP:
                (p0, _), (p1, _) = self._states[k - 1], self._states[k]
                w = (stamp - self._stamps[k - 1]) / (self._stamps[k] - self._stamps[k - 1])
                return (1.0 - w) * p0 + w * p1
            if k > 0 and stamp - self._stamps[k - 1] <= MAX_PROPRIO_GAP:
                p, v = self._states[k - 1]
                return p + v * (stamp - self._stamps[k - 1])
            return None


class Perception:
    """Frame sets to camera packets (module docstring): the process's logic, without the wire."""

    def __init__(self, cameras: tuple[cam.PlateCamera, ...], robot: RobotState, counters: Counters | None = None,
                 reporter: Reporter | None = None):
        from swingrl.sim.tag_detection import TagDetector

        self.cameras, self.tags = cameras, cam.tag_layout()
        self.detector = TagDetector(self.tags)
        self.robot = robot
        self.counters = counters or Counters()
        self.reporter = reporter or Reporter()
        self._rows = CameraRows((MAX_RATE_GAP + 0.5) * CONTROL_DT)
        import cv2

        self._cv2_error = cv2.error  # OpenCV's own exception: a frame or a corner set it cannot take

    def process(self, stamp: float, images: dict[int, np.ndarray | None]) -> tuple[messages.CameraPacket | None,
                                                                                    dict]:
        """The packet of one frame set captured at rig time ``stamp`` (None: lost) and its log record. ``images``
        maps a camera's index to its image, or None for a frame that did not decode (a missing key: no frame)."""
        began = time.perf_counter()
        counters = self.counters
        counters.frame_sets += 1
        record = {"stamp": stamp, "tags": {}, "missing": [], "corrupt": []}
        detections = []
        for k, camera in enumerate(self.cameras):
            frames = counters.camera(k)
            image = images.get(k, _MISSING)
            if image is _MISSING:
                frames["missing"] += 1
                record["missing"].append(k)
                continue
            if image is None:
                frames["corrupt"] += 1
                record["corrupt"].append(k)
                self.reporter.once(("corrupt", k), f"camera {k}: a frame that does not decode (counted as lost)")
                continue
            try:
                found = self.detector.detect(image, k, camera.intrinsics)
            except (ValueError, self._cv2_error) as err:
                frames["corrupt"] += 1
                record["corrupt"].append(k)
                self.reporter.once(("unreadable", k), f"camera {k}: {err} (counted as lost)")
                continue
            frames["frames"] += 1
            record["tags"][str(k)] = len(found)
            detections += found
        packet, why = None, None
        if not detections:
            why = "no tag" if record["tags"] else "no frame"
        else:
            try:
                pose = cam.estimate_pose(detections, self.cameras, self.tags)
            except self._cv2_error:
                pose = None
            ee = self.robot.position_at(stamp)
            if pose is None:
                why = "no pose"
            elif not (np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.rotation))
                      and np.linalg.norm(pose.position) <= MAX_REACH):
                why = "implausible pose"
            elif ee is None:
                why = "no robot state"
                self.reporter.once("no robot state", "no proprio near a frame's capture stamp: is the rig "
                                                     "publishing proprio? (counted as lost)")
            else:
                state = np.zeros(spaces.STATE_DIM)
                state[spaces.CAMERA] = self._rows.rows(stamp, pose, ee)
                packet = messages.CameraPacket.from_state(stamp, state)
                counters.packets += 1
        if why is not None:
            counters.lost[why] += 1
        record["lost"] = why
        work = 1000.0 * (time.perf_counter() - began)
        counters.work_ms.append(work)
        record["ms"] = round(work, 3)
        return packet, record


class SimFrames:
    """The frame sets of ``swingrl rig sim --cameras``: images gathered by capture stamp (filled on the transport's
    thread; :meth:`next` on the main thread)."""

    def __init__(self, cameras: int, gather: float, counters: Counters, reporter: Reporter):
        self._cameras, self._gather = cameras, gather
        self._counters, self._reporter = counters, reporter
        self._cond = threading.Condition()
        self._sets: dict[float, dict] = {}  # stamp -> {camera: image or None}
        self._first: dict[float, float] = {}  # stamp -> wall time of its first image
        self._done_until = -math.inf  # stamps at or before this were processed

    def on_image(self, payload: bytes) -> None:
        
        try:
            frame = decode_image(payload)
        except messages.MessageError as err:
            self._counters.rejected["bad image"] += 1
            self._reporter.once("bad image", f"an image payload refused: {err}")
            return
        if frame.camera >= self._cameras:
            self._counters.rejected["unknown camera"] += 1
            self._reporter.once(("unknown camera", frame.camera),
                                f"an image of camera {frame.camera}, which the calibration lacks (refused)")
            return
        with self._cond:
            if frame.capture_stamp <= self._done_until:
                self._counters.rejected["old stamp"] += 1
                self._reporter.once("old stamp", "an image stamped at or before a processed frame set (refused)")
                return
            self._sets.setdefault(frame.capture_stamp, {})[frame.camera] = frame.image
            self._first.setdefault(frame.capture_stamp, time.monotonic())
            self._cond.notify_all()

    def next(self, timeout: float) -> tuple[float, dict] | None:
        """The oldest frame set that is complete or has waited ``gather``; None after ``timeout`` wall seconds."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                now = time.monotonic()
                if self._sets:
                    stamp = min(self._sets)
                    ready_at = self._first[stamp] + self._gather
                    if len(self._sets[stamp]) == self._cameras or now >= ready_at:
                        images = self._sets.pop(stamp)
                        del self._first[stamp]
                        self._done_until = stamp
                        return stamp, images
                    wait = min(ready_at, deadline) - now
                else:
                    wait = deadline - now
                if wait <= 0:
                    return None
                self._cond.wait(wait)


class CaptureFrames:
    """Frame sets from OpenCV capture devices and files, one per camera, at ``fps`` on the rig clock."""

    def __init__(self, sources: tuple[str, ...], cameras: tuple[cam.PlateCamera, ...], clock: RigClock, fps: float,
                 counters: Counters, reporter: Reporter):
        import cv2

        self._cv2, self._clock, self._period = cv2, clock, 1.0 / fps
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # its own lines: ours say it once
        self._counters, self._reporter = counters, reporter
        self._failures = [0] * len(sources)
        self._captures = []
        for k, source in enumerate(sources):
            kind, _, target = source.partition(":")
            capture = cv2.VideoCapture(int(target)) if kind == "device" else cv2.VideoCapture(target)
            if not capture.isOpened():
                reporter.once(("no camera", k), f"camera {k}: {source} does not open (its frames are counted "
                                                f"as missing)")
                capture = None
            self._captures.append(capture)
        self._next = clock.now()

    def next(self, timeout: float) -> tuple[float, dict]:
        """The next frame set, at its time on the ``fps`` grid (a camera that gave no frame is absent from it)."""
        self._clock.sleep_until(self._next)
        self._next = max(self._next + self._period, self._clock.now())
        grabbed = [capture is not None and capture.grab() for capture in self._captures]
        stamp = self._clock.now()
        images = {}
        for k, (capture, ok) in enumerate(zip(self._captures, grabbed)):
            if ok:
                ok, frame = capture.retrieve()
                images[k] = self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2GRAY) if ok and frame is not None \
                    and frame.ndim == 3 else (frame if ok else None)
                self._failures[k] = 0
            else:
                self._failures[k] += 1
                if self._failures[k] == STALL_FRAMES and self._captures[k] is not None:
                    self._reporter.once(("stopped", k), f"camera {k} stopped delivering frames (counted as "
                                                        "missing)")
        return stamp, images  # no image at all: every camera missing from this set

    def close(self) -> None:
        for capture in self._captures:
            if capture is not None:
                capture.release()


def check_sources(sources: tuple[str, ...], cameras: int) -> None:
    if sources == ("sim",):
        return
    if len(sources) != cameras:
        raise ValueError(f"--source: give `sim`, or one device:N or file:PATH per calibrated camera ({cameras}), "
                         f"got {len(sources)}")
    for source in sources:
        kind, _, target = source.partition(":")
        if kind == "device" and target.isdigit():
            continue
        if kind == "file" and target:
            continue
        raise ValueError(f"--source {source!r}: use sim, device:N (a capture device's number) or file:PATH")


def main(cfg: PerceiveConfig) -> int:
    cameras = load_calibration(cfg.calibration)
    check_sources(cfg.source, len(cameras))
    for name, value in (("--fps", cfg.fps), ("--gather", cfg.gather), ("--time-scale", cfg.time_scale)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value}")
    counters, reporter, robot = Counters(), Reporter(), RobotState()
    perception = Perception(cameras, robot, counters, reporter)
    clock = RigClock(time.monotonic() if cfg.epoch is None else cfg.epoch, cfg.time_scale)
    sim = cfg.source == ("sim",)
    frames = SimFrames(len(cameras), cfg.gather, counters, reporter) if sim else None

    def on_payload(kind: str, payload: bytes, arrival: float) -> None:
        if kind == "image":
            frames.on_image(payload)
            return
        try:
            if not robot.add(decode_as(kind, payload)):
                raise messages.MessageError("a proprio with a non-finite number")
        except messages.MessageError as err:
            counters.rejected["bad proprio"] += 1
            reporter.once("bad proprio", f"a proprio message refused: {err}")

    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    log = open(cfg.log, "w") if cfg.log is not None else None
    ended = time.monotonic() + cfg.duration if cfg.duration is not None else math.inf
    with Link(cfg.rig, listen=cfg.listen, connect=cfg.connect, sends=("camera", "camera_alive"),
              receives=(("image",) if sim else ()) + ("proprio",), on_payload=on_payload, clock=clock.now,
              zenoh_config=cfg.zenoh_config, insecure=cfg.insecure) as link:
        if not sim:
            frames = CaptureFrames(cfg.source, cameras, clock, cfg.fps, counters, reporter)
        print(json.dumps({"ready": True, "cameras": len(cameras)}), flush=True)
        try:
            while not stop.is_set() and time.monotonic() < ended and (cfg.frames is None
                                                                     or counters.frame_sets < cfg.frames):
                got = frames.next(timeout=0.1)
                if got is None:
                    continue
                stamp, images = got
                packet, record = perception.process(stamp, images)
                if images:  # the pipeline processed a frame (seen, lost or corrupt): it is alive
                    link.send(messages.CameraAlive(stamp))
                if packet is not None:
                    link.send(packet)
                if log is not None:
                    log.write(json.dumps(record) + "\n")
        finally:
            if not sim:
                frames.close()
            if log is not None:
                log.close()
    print(json.dumps(counters.summary()), flush=True)
    return 0
