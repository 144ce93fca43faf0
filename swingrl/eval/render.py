"""`swingrl render`: a video of one episode played by any method of the method table, and the frame strip of an
episode (frames at uniform times plus the swing offset at every step) for the paper's motion figure.

Both need offscreen GL (:func:`swingrl.sim.render.use_offscreen_gl`) before ``mujoco`` is imported: call them in a
process that has not imported it yet (MUJOCO_GL is read at import).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from swingrl.sim.config import EndEffectorName, EnvConfig
from swingrl.sim.render import MissingLibraryError, use_offscreen_gl

__all__ = ["MissingLibraryError", "RenderConfig", "episode_frames", "main"]


@dataclass(frozen=True)
class RenderConfig:
    level: str = "L0"
    """Ladder level L0 … L6 (L6 Storm is beyond the paper), or a variant such as L4:loss=0.3,delay=2 (see
    `swingrl eval --help`)."""
    episode: int = 0
    """Episode index (a pure function of level, episode, seed)."""
    seed: int = 0
    """Benchmark seed."""
    out: Path = Path("episode.mp4")
    """Output video (.mp4 or .gif)."""
    method: str = "prior"
    """Any method of the method table (`swingrl eval --help`), e.g. swingrl; learned ones load the shipped artifact."""
    width: int = 320
    """Video width in pixels (>= 1)."""
    height: int = 240
    """Video height in pixels (>= 1)."""
    robot: EndEffectorName = "gantry"
    """What carries the payload: the ideal slide gantry or the KUKA LBR iiwa 14 arm."""


def main(cfg: RenderConfig) -> int:
    from swingrl.levels import get_level

    level = get_level(cfg.level)  # a bad level or size is reported before the library check and any simulation
    if cfg.width < 1 or cfg.height < 1:
        raise ValueError(f"--width and --height must be positive pixel counts, got {cfg.width} x {cfg.height}")
    use_offscreen_gl()
    import imageio.v2 as imageio

    from swingrl.agents.methods import make_agent
    from swingrl.rollout import play
    from swingrl.sim.env import HoistEnv

    agent = make_agent(cfg.method, level)  # a bad method name fails here, before the episode
    env = HoistEnv(level, config=EnvConfig(end_effector=cfg.robot), render_mode="rgb_array",
                   render_size=(cfg.height, cfg.width))
    frames = []
    info = play(env, agent, cfg.episode, cfg.seed, on_step=lambda: frames.append(env.render())).infos[-1]
    env.close()
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(cfg.out, frames, fps=env.metadata["render_fps"])
    outcome = "strict success" if info["success_strict"] else ("broad success" if info["success_broad"] else info["failure"])
    print(f"wrote {cfg.out} ({len(frames)} frames): {cfg.method} on {level.name} ({cfg.robot}), episode {cfg.episode} "
          f"-> {outcome}")
    return 0


def episode_frames(method: str, level: str, episode: int = 0, seed: int = 0, count: int = 10,
                   size: tuple[int, int] = (240, 320), checkpoint: Path | None = None) -> dict:
    """``count`` uniformly time-sampled frames of one episode played by ``method``, and the payload's swing
    offset r = p_payload − p_ee (horizontal, m) at every step: what a frame strip with its swing envelope needs.

    The episode is played twice (it is a pure function of its key): once to learn its length and the swing
    offsets, once rendering only the sampled steps. Returns ``frames`` (count, H, W, 3) uint8, ``steps`` (count,),
    ``swing_offset`` (T+1, 2), ``dt`` and ``outcome``. Raises MissingLibraryError without OSMesa; call it in a
    process that has not imported mujoco yet (MUJOCO_GL is read at import)."""
    import numpy as np

    from swingrl import spaces
    from swingrl.levels import get_level

    use_offscreen_gl()
    from swingrl.agents.methods import make_agent
    from swingrl.rollout import play
    from swingrl.sim.env import HoistEnv

    level_ = get_level(level)
    env = HoistEnv(level_, render_mode="rgb_array", render_size=size)
    log = play(env, make_agent(method, level_, checkpoint), episode, seed)
    offsets = log.column("state")[:, spaces.SWING_OFFSET]
    steps = np.unique(np.linspace(0, log.length, count).round().astype(int))
    frames, step = [], iter(range(log.length + 1))

    def grab() -> None:
        if next(step) in steps:
            frames.append(env.render())

    replay = play(env, make_agent(method, level_, checkpoint), episode, seed, on_step=grab)
    env.close()
    if replay.length != log.length:  # episodes are deterministic; a mismatch is a bug worth a loud error
        raise RuntimeError(f"{method} on {level_.name} episode {episode}: replay took {replay.length} steps, "
                           f"not {log.length}")
    final = log.outcome
    outcome = ("strict success" if final["success_strict"] else
               "broad success" if final["success_broad"] else str(final["failure"]))
    return dict(frames=np.stack(frames), steps=steps, swing_offset=offsets, dt=log.control_dt, outcome=outcome)
