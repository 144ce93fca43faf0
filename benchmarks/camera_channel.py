"""The plate cameras' channel beside the statistical one: its cost per control step, and what it loses.

    python benchmarks/camera_channel.py [--episodes 16] [--level L4] [--out docs/results/camera_channel.txt]

The prior with the shipped world model (prior-wm) plays the same tuning episodes (``episodes.TUNING``, never the
benchmark's) of the level with the statistical channel and with ``cameras=3``, ``cameras=2``, ``cameras=1`` and
``cameras=1,blind=5``. Per channel: wall seconds per env step (the variants in turn within each episode, so a slow
phase of the machine hits all of them), the fraction of frames lost, the mean length of a run of lost frames, the
mean observation age, the tags seen per frame, and the RMS error of the packets' swing offset, swing rate, height
error, vertical speed and tilt against the true state at their capture step (what a camera's geometry does to each
entry).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from swingrl import spaces
from swingrl.agents.methods import make_agent
from swingrl.episodes import TUNING
from swingrl.sim.env import HoistEnv
from swingrl.sim.scenario import sample

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("", ":cameras=3", ":cameras=2", ":cameras=1", ":cameras=1,blind=5")


def play(spec: str, episode: int) -> dict:
    env = HoistEnv(spec)
    obs, _ = env.reset(options={"episode": episode})
    agent = make_agent("prior-wm", spec.partition(":")[0])
    agent.reset(obs)
    ages, began, steps, done = [], time.perf_counter(), 0, False
    truth, errors, seconds = [env.core.state[0].copy()], [], 0.0
    while not done:
        action = agent.act(obs)
        began = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        seconds += time.perf_counter() - began
        truth.append(info["state"].copy())
        ages.append(int(obs["observation_age"][0]))
        errors.append(np.asarray(obs["packet"]) - truth[int(obs["capture_step"][0])])
        steps, done = steps + 1, terminated or truncated
    channel = env.core.camera_channels[0]
    if channel is None:  # the statistical channel's losses were drawn with its scenario
        lost = sample(spec, episode, horizon=env.config.episode_steps,
                      control_dt=env.config.control_dt).channel_draws.lost[1:steps + 1]
    else:
        lost = channel.lost[1:steps + 1]
    return {"seconds": seconds, "steps": steps, "lost": lost, "ages": ages, "errors": np.array(errors),
            "tags": None if channel is None else float(channel.detections[:steps + 1].mean())}


def burst_lengths(lost: np.ndarray) -> list[int]:
    runs, n = [], 0
    for flag in lost.tolist():
        if flag:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    return runs + ([n] if n else [])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--level", default="L4")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "camera_channel.txt")
    args = parser.parse_args()
    results = {v: [] for v in VARIANTS}
    for episode in TUNING.indices(args.episodes):
        for k in range(len(VARIANTS)):  # rotating order within each episode
            v = VARIANTS[(episode + k) % len(VARIANTS)]
            results[v].append(play(args.level + v, int(episode)))
    lines = [f"`python benchmarks/camera_channel.py{''.join(' ' + a for a in sys.argv[1:])}`", "",
             f"prior-wm on {args.episodes} tuning episodes of {args.level} (from {TUNING.start}); per channel:", "",
             "| channel | ms per env step | × statistical | frames lost | mean burst (steps) | mean age (steps) | "
             "tags per frame | RMS error: r (mm), ṙ (mm/s), Δz (mm), ż (mm/s), tilt (mrad) |",
             "|---|---|---|---|---|---|---|---|"]
    base = sum(r["seconds"] for r in results[""]) / sum(r["steps"] for r in results[""])
    for v, rows in results.items():
        per_step = sum(r["seconds"] for r in rows) / sum(r["steps"] for r in rows)
        lost = np.concatenate([r["lost"] for r in rows])
        bursts = [b for r in rows for b in burst_lengths(r["lost"])]
        tags = "–" if rows[0]["tags"] is None else f"{np.mean([r['tags'] for r in rows]):.1f}"
        errors = np.concatenate([r["errors"] for r in rows])
        rms = [1000 * np.sqrt(np.mean(errors[:, part] ** 2)) for part in
               (spaces.SWING_OFFSET, spaces.SWING_RATE, spaces.HEIGHT_ERROR, spaces.PAYLOAD_VZ, spaces.TILT)]
        lines.append(f"| {args.level + v} | {1000 * per_step:.2f} | {per_step / base:.2f} | {lost.mean():.3f} | "
                     f"{np.mean(bursts) if bursts else 0:.1f} | {np.mean([a for r in rows for a in r['ages']]):.2f} | "
                     f"{tags} | {rms[0]:.1f}, {rms[1]:.0f}, {rms[2]:.1f}, {rms[3]:.0f}, {rms[4]:.1f} |")
    text = "\n".join(lines)
    print(text)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
