"""How long the paper's evaluation takes here: episodes per minute per method, and MPC solve time per step.

Each method plays a few episodes of one level through the real harness (`swingrl.eval.evaluate`: process pool,
records on disk), once with N and once with 2N episodes; the difference gives the steady rate and the rest is
pool start-up (worker imports), which a full run pays once. The projection for pid+mpc+prior × L0–L4 × 256
episodes uses the measured level's rates for every level. The MPC's QP is timed per control step over one
in-process episode (target: median < 5 ms).

    python benchmarks/eval_speed.py                  # 8 and 16 L1 episodes per method on 2 workers
    python benchmarks/eval_speed.py --episodes 16 --level L3
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from rich.console import Console
from rich.table import Table

from swingrl.agents.methods import METHODS, make_agent
from swingrl.eval.evaluate import EvalConfig, evaluate, run_episode
from swingrl.eval.metrics import RECORDS_FILE, load_records
from swingrl.sim.env import HoistEnv


@dataclass(frozen=True)
class SpeedConfig:
    methods: tuple[str, ...] = ("pid", "mpc", "prior")
    level: str = "L1"  # the level the rates are measured on
    episodes: int = 8  # N: per method, the harness runs N and 2N
    workers: int = 2
    full_levels: int = 5  # projection: L0–L4 …
    full_episodes: int = 256  # … × the paired set
    mpc_episode: int = 0  # the episode whose MPC solves are timed


def harness_seconds(method: str, episodes: int, cfg: SpeedConfig) -> tuple[float, float]:
    """(wall seconds, mean control steps per episode) of ``episodes`` episodes of ``method`` through the harness."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        evaluate(EvalConfig(methods=(method,), levels=(cfg.level,), episodes=episodes, workers=cfg.workers,
                            out=Path(tmp)), console=Console(quiet=True))
        elapsed = time.perf_counter() - start
        steps = np.mean([r.steps for r in load_records(Path(tmp) / RECORDS_FILE).values()])
    return elapsed, float(steps)


def mpc_solve_times(cfg: SpeedConfig) -> np.ndarray:
    """Wall time (s) of every MPC solve over one episode, measured by wrapping the controller's solve()."""
    agent = make_agent("mpc", cfg.level)
    solve, times = agent.controller.solve, []

    def timed(state):
        start = time.perf_counter()
        plan = solve(state)
        times.append(time.perf_counter() - start)
        return plan

    agent.controller.solve = timed
    run_episode(HoistEnv(cfg.level), agent, "mpc", cfg.mpc_episode, seed=0)
    return np.array(times)


def main(cfg: SpeedConfig) -> None:
    console = Console()
    n = cfg.episodes
    table = Table(title=f"{cfg.level}, {n} vs {2 * n} episodes per method, {cfg.workers} workers")
    for column in ("method", "episodes / min", "steps / episode", "start-up (s)",
                   f"{cfg.full_levels}×{cfg.full_episodes} episodes"):
        table.add_column(column, justify="right")
    work_min, startups = 0.0, []
    for method in cfg.methods:
        short, steps = harness_seconds(method, n, cfg)
        long, _ = harness_seconds(method, 2 * n, cfg)
        rate = 60.0 * n / (long - short)
        startups.append(short - 60.0 * n / rate)
        minutes = cfg.full_levels * cfg.full_episodes / rate
        work_min += minutes
        table.add_row(method, f"{rate:.0f}", f"{steps:.0f}", f"{startups[-1]:.1f}", f"{minutes:.1f} min")
    console.print(table)
    total_min = work_min + np.median(startups) / 60.0
    console.print(f"projected {'+'.join(cfg.methods)} × {cfg.full_levels} levels × {cfg.full_episodes} episodes: "
                  f"{total_min:.1f} min on {cfg.workers} workers (target ≤ 20 min on 2 cores)")
    if any(METHODS[m].controller == "mpc" for m in cfg.methods):
        times = 1e3 * mpc_solve_times(cfg)
        console.print(f"MPC solve per control step ({len(times)} steps, {cfg.level} episode {cfg.mpc_episode}): "
                      f"median {np.median(times):.2f} ms, p95 {np.percentile(times, 95):.2f} ms, "
                      f"max {times.max():.2f} ms (target median < 5 ms)")


if __name__ == "__main__":
    main(tyro.cli(SpeedConfig))
