"""`swingrl render`: a video of one episode under a simple scripted controller (offscreen, OSMesa on CPUs)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swingrl import spaces


@dataclass(frozen=True)
class RenderConfig:
    level: str = "L0"
    """Ladder level, L0 … L5."""
    episode: int = 0
    """Episode index (a pure function of level, episode, seed)."""
    seed: int = 0
    """Benchmark seed."""
    out: Path = Path("episode.mp4")
    """Output video (.mp4 or .gif)."""
    width: int = 320
    height: int = 240


def scripted_action(state: np.ndarray) -> np.ndarray:
    """Carry the end-effector over the target with swing damping, descend once aligned. A demo, not a baseline."""
    e = -state[spaces.PAYLOAD_OFFSET]
    r_dot = state[spaces.SWING_RATE]
    v_xy = 0.6 * e + 0.5 * r_dot
    aligned = np.linalg.norm(e) < 0.006 and np.linalg.norm(r_dot) < 0.03
    return np.array([v_xy[0], v_xy[1], -0.05 if aligned else 0.0])


def main(cfg: RenderConfig) -> int:
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    import imageio.v2 as imageio

    from swingrl.sim.env import HoistEnv

    env = HoistEnv(cfg.level, render_mode="rgb_array", render_size=(cfg.height, cfg.width))
    obs, info = env.reset(seed=cfg.seed, options={"episode": cfg.episode})
    frames = [env.render()]
    done = False
    while not done:
        # The demo controller uses the received packet completed with proprioception (no privileged state).
        state = spaces.complete_with_proprio(obs["packet"], obs["proprio"])
        obs, _, terminated, truncated, info = env.step(scripted_action(state))
        frames.append(env.render())
        done = terminated or truncated
    env.close()
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(cfg.out, frames, fps=env.metadata["render_fps"])
    outcome = "strict success" if info["success_strict"] else ("broad success" if info["success_broad"] else info["failure"])
    print(f"wrote {cfg.out} ({len(frames)} frames): {cfg.level} episode {cfg.episode} -> {outcome}")
    return 0
