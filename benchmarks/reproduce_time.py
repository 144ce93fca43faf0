"""How long the full `swingrl reproduce` takes, projected from a --quick run without running it in full.

The quick run's records give every cell's mean episode length in control steps (the first 16 of the same paired
episodes the full run plays). A few episodes per method, played in this process, give each method's CPU seconds
per control step (process time, so a busy machine inflates it less than wall time). The projection is
Σ_cells (full episodes × mean steps × CPU s/step) / workers, plus one pool start-up per evaluation. It
assumes one worker per core and nothing else running; `swingrl reproduce` also records each session's real
wall time in REPORT.md.

    python benchmarks/reproduce_time.py results/quick            # after `swingrl reproduce --quick --out results/quick`
    python benchmarks/reproduce_time.py results/quick --workers 2 --episodes 4
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro
from rich.console import Console
from rich.table import Table

from swingrl.agents.methods import make_agent
from swingrl.eval import reproduce as rep
from swingrl.eval.experiments import SEED_METHODS
from swingrl.eval.evaluate import run_episode
from swingrl.eval.metrics import RECORDS_FILE, load_records
from swingrl.levels import get_level
from swingrl.sim.env import HoistEnv


@dataclass(frozen=True)
class TimeConfig:
    results: Annotated[Path, tyro.conf.Positional]  # a `swingrl reproduce --quick` results directory
    workers: int = 2  # cores of the machine the projection is for
    episodes: int = 3  # per method, played here to time a control step
    level: str = "L4"  # the level those episodes are played on
    startup_s: float = 6.0  # one pool start-up (worker imports, torch), per evaluation


def cpu_seconds_per_step(method: str, cfg: TimeConfig) -> float:
    env = HoistEnv(get_level(cfg.level))
    run_episode(env, make_agent(method, cfg.level), method, 0, 0)  # warm-up: imports, first model build
    steps, start = 0, time.process_time()
    for episode in range(1, cfg.episodes + 1):
        record, _ = run_episode(env, make_agent(method, cfg.level), method, episode, 0)
        steps += record.steps
    return (time.process_time() - start) / steps


def main(cfg: TimeConfig) -> None:
    full = rep.ReproduceConfig()
    rows, total_cpu, evaluations = [], 0.0, 0
    per_step: dict[str, float] = {}
    for experiment in rep.EXPERIMENTS:
        records = load_records(cfg.results / experiment.name / RECORDS_FILE).values()
        steps = defaultdict(list)
        for r in records:
            steps[(r.method, r.level)].append(r.steps)
        n_full = rep.episodes_per_cell(full, experiment)
        cpu, episodes = 0.0, 0
        for (method, level), lengths in sorted(steps.items()):
            if method not in per_step:
                per_step[method] = cpu_seconds_per_step(method, cfg)
            cpu += n_full * sum(lengths) / len(lengths) * per_step[method]
            episodes += n_full
        # Table III (a) adopts Table II's records: only its own methods' cells cost anything.
        if experiment.name == "table3a":
            shared = {m for m in experiment.methods if m in rep.EXPERIMENTS[0].methods}
            own = [k for k in steps if k[0] not in shared]
            cpu = sum(n_full * sum(steps[k]) / len(steps[k]) * per_step[k[0]] for k in own)
            episodes = n_full * len(own)
        total_cpu += cpu
        evaluations += 1 if episodes else 0
        rows.append((experiment.name, episodes, cpu))
    # What the full run adds where the artifacts exist: the w/o-curriculum rows cost what SwingRL's L1–L4 cells
    # cost, and each extra seed what its method's L4 cell costs.
    table2 = load_records(cfg.results / "table2" / RECORDS_FILE).values()

    def cell_cpu(method: str, levels: tuple[str, ...]) -> float:
        lengths = [r.steps for r in table2 if r.method == method and r.level in levels]
        return 256 * len(levels) * sum(lengths) / max(len(lengths), 1) * per_step.get(method, 0.0)

    optional = [("swingrl-no-curriculum (if shipped)", 4 * 256, cell_cpu("swingrl", ("L1", "L2", "L3", "L4")))]
    optional += [(f"seeds: {m} × {len(full.extra_seeds)} (if trained)", 256 * len(full.extra_seeds),
                  len(full.extra_seeds) * cell_cpu(m, ("L4",))) for m in SEED_METHODS]
    table = Table(title=f"full `swingrl reproduce`, projected from {cfg.results} on {cfg.workers} workers")
    for column in ("experiment", "episodes", "CPU min", f"wall min on {cfg.workers}"):
        table.add_column(column, justify="right")
    for name, episodes, cpu in rows:
        table.add_row(name, str(episodes), f"{cpu / 60:.1f}", f"{cpu / 60 / cfg.workers:.1f}")
    for name, episodes, cpu in optional:
        table.add_row(f"[dim]{name}[/dim]", str(episodes), f"{cpu / 60:.1f}", f"{cpu / 60 / cfg.workers:.1f}")
    wall = total_cpu / cfg.workers + evaluations * cfg.startup_s
    extra = sum(cpu for _, _, cpu in optional) / cfg.workers + len(optional) * cfg.startup_s
    console = Console()
    console.print(table)
    console.print("CPU ms per control step: " + ", ".join(f"{m} {1e3 * s:.2f}" for m, s in per_step.items()))
    console.print(f"projected wall time with the shipped checkpoints: {wall / 60:.1f} min (+ Fig. 4, under a minute); "
                  f"with every optional row too: {(wall + extra) / 60:.1f} min")


if __name__ == "__main__":
    main(tyro.cli(TimeConfig))
