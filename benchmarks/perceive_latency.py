"""`swingrl rig perceive`'s work per frame set: tag detection and pose for three 640×480 frames, on one core.

    python benchmarks/perceive_latency.py [--sets 200] [--out docs/results/perceive_latency.txt]

Frames: the three plate cameras rendered (offscreen, OSMesa) on tuning episodes of L3–L5 played by the prior
(``episodes.CAMERA_FRAMES``, never the benchmark's), one frame set per second of each episode. The process is
pinned to one core and OpenCV to one thread; each set goes through :class:`swingrl.rig.perceive.Perception`
(detection in all three images, PnP, the packet's rows) as the process runs it. Printed: p50, p99 and max over
the sets, split into detection and the rest, and the p99 against the aim of 30 ms (a ratio below 1 meets
it). Rendering is not timed (it stands in for the cameras).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from swingrl.sim.render import use_offscreen_gl

use_offscreen_gl()  # before mujoco is imported

import numpy as np  # noqa: E402

from swingrl.agents.methods import make_agent  # noqa: E402
from swingrl.episodes import CAMERA_FRAMES  # noqa: E402
from swingrl.rig import messages  # noqa: E402
from swingrl.rig.perceive import Perception, RobotState  # noqa: E402
from swingrl.rollout import play  # noqa: E402
from swingrl.sim import cameras as cam  # noqa: E402
from swingrl.sim.camera_render import CameraRenderer  # noqa: E402
from swingrl.sim.env import HoistEnv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
AIM_MS = 30.0  # the perception aim: p99 per set of three frames, on one core
LEVELS = ("L3", "L4", "L5")


def frame_sets(count: int) -> list[tuple[float, list[np.ndarray], np.ndarray]]:
    """``count`` rendered frame sets (stamp, three images, plate position), one per second of the episodes."""
    sets, cameras = [], cam.plate_cameras(3)
    episode = CAMERA_FRAMES.start + 50  # the validation command uses the first episodes of the range
    while len(sets) < count:
        for name in LEVELS:
            env = HoistEnv(name)
            state = {}

            def grab():
                t = int(env.core.t[0])
                if t % 10 or len(sets) >= count:
                    return
                state.setdefault("renderer", CameraRenderer(env.scenario.physical, cameras))
                _, data = env.core.mj_data(0)
                plate = data.xpos[env.core.models[0].body("end_effector").id].copy()
                sets.append((len(sets) * 0.1, state["renderer"].render(data.qpos), plate))

            play(env, make_agent("prior", env.level), episode, 0, on_step=grab)
            if "renderer" in state:
                state["renderer"].close()
        episode += 1
    return sets


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sets", type=int, default=200)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "perceive_latency.txt")
    args = parser.parse_args()
    import cv2

    sets = frame_sets(args.sets)
    core = sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {core})
    cv2.setNumThreads(1)
    robot = RobotState()
    for stamp, _, plate in sets:
        robot.add(messages.Proprio(stamp, tuple(float(v) for v in plate), (0.0, 0.0, 0.0)))
    perception = Perception(cam.plate_cameras(3), robot)
    detect_ms, total_ms = [], []
    detect = perception.detector.detect
    spent = [0.0]

    def timed_detect(*a, **k):
        began = time.perf_counter()
        try:
            return detect(*a, **k)
        finally:
            spent[0] += time.perf_counter() - began

    perception.detector.detect = timed_detect
    perception.process(sets[0][0], dict(enumerate(sets[0][1])))  # warm-up (first calls allocate)
    lost = 0
    for stamp, images, _ in sets:
        spent[0] = 0.0
        began = time.perf_counter()
        packet, _ = perception.process(stamp + 1e-3, dict(enumerate(images)))
        total_ms.append(1000 * (time.perf_counter() - began))
        detect_ms.append(1000 * spent[0])
        lost += packet is None
    total, det = np.array(total_ms), np.array(detect_ms)
    rest = total - det

    def row(name, values):
        return (f"| {name} | {np.percentile(values, 50):.1f} | {np.percentile(values, 99):.1f} | "
                f"{values.max():.1f} |")

    lines = [f"`python benchmarks/perceive_latency.py{''.join(' ' + a for a in sys.argv[1:])}`", "",
             f"{len(sets)} sets of three 640×480 rendered frames (L3–L5 tuning episodes from "
             f"{CAMERA_FRAMES.start + 50}), one core (cpu {core}), OpenCV on one thread; {lost} sets without a "
             "packet.", "",
             "| part | p50 (ms) | p99 (ms) | max (ms) |", "|---|---|---|---|",
             row("detection (3 images)", det), row("pose and packet", rest), row("frame set", total), "",
             f"p99 / aim ({AIM_MS:g} ms): {np.percentile(total, 99) / AIM_MS:.2f}"]
    text = "\n".join(lines)
    print(text)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
