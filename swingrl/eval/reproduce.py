"""`swingrl reproduce`: every experiment of the paper's Sec. IV from the shipped checkpoints, into one REPORT.md.

The experiments are data (:data:`EXPERIMENTS`): methods × levels (or level variants) × paired episodes, and the
method the others are compared with. Each is one :func:`swingrl.eval.evaluate.evaluate` into its own folder
``OUT/<experiment>/`` (records, summary.json, summary.md), so its per-episode records are kept, an interrupted
run resumes by rerunning the same command, and records an earlier experiment already holds (Table III(a)'s
SwingRL rows are Table II's) are adopted instead of replayed. ``OUT/REPORT.md`` is a rendering of those records
only, beside the paper's numbers (:mod:`swingrl.eval.paper_numbers`): ``--render-only`` writes the same file from
the records on disk without simulating anything.

* Table II: PID, MPC, Residual-RL, SwingRL (and the prior with and without the world model) on L0–L4.
* Table III (a) ours / w/o residual (swingrl-no-residual) / w/o curriculum (swingrl-no-curriculum) on L1–L4;
  (b) SwingRL vs w/o WM on L4 with the delay (1 or 2 control periods = 100 or 200 ms) and loss (0.3, 0.5)
  pinned; (c) mean-wind bands of L4, 128 episodes each, and an 8–10 m/s band beyond the paper.
* Table IV counterpart on the rig proxy L5: natural loss ≈ 0.03 and injected loss 0.3, 0.5.
* Seeds: L4 of every extra training seed found under ``--seeds-dir`` (``swingrl sweep --publish``), mean ± std.
* Fig. 3 from Table II's traces; Fig. 4 counterpart: a frame strip of one L5 episode per method (needs OSMesa).
* Beyond the paper: L6 Storm (L4 in 6–10 m/s of turbulent wind, docs/storm.md), 30 s and 60 s episodes, every
  method against prior-wm, with how the episodes ended.

A learned method whose checkpoint is missing is reported as not available, with the command that trains it;
the rest of the report is complete. ``--quick`` plays 16 episodes per cell (the same first 16 episodes: a later
full run into the same OUT keeps them).
"""

from __future__ import annotations

import json
import multiprocessing
import time
from dataclasses import asdict
from pathlib import Path
from typing import Iterable

from rich.console import Console

from swingrl import artifacts, versions
from swingrl.agents.methods import METHODS
from swingrl.eval.backends import Backend, make_backend
from swingrl.eval.evaluate import EvalConfig, adopt_records, evaluate, run_resumable
from swingrl.eval.experiments import (EXPERIMENTS, REPORT_FILE, RUN_FILE, SEED_METHODS, TIMING_FILE, Experiment,
                                      ReproduceConfig, episodes_per_cell, read_json, seed_runs, selected_steps,
                                      show_path, unavailable_methods)
from swingrl.eval.figures import figure4
from swingrl.eval.metrics import RECORDS_FILE, load_records
from swingrl.eval.reproduce_report import render_report
from swingrl.runfiles import jsonable, locked

__all__ = ["EXPERIMENTS", "Experiment", "REPORT_FILE", "RUN_FILE", "ReproduceConfig", "TIMING_FILE", "episodes_per_cell",
           "main", "render_report", "reproduce"]  # the command, and the catalogue it runs (swingrl.cli, tests)


def _timed_evaluate(eval_cfg: EvalConfig, backend: Backend, console: Console, sources: Iterable[Path] = ()) -> None:
    """evaluate() with the records of ``sources`` adopted first, and the session's cost appended to timing.json."""
    out = Path(eval_cfg.out)
    adopt_records(eval_cfg, sources)
    before = len(load_records(out / RECORDS_FILE))
    start = time.perf_counter()
    evaluate(eval_cfg, console=console, backend=backend)
    seconds = time.perf_counter() - start
    played = len(load_records(out / RECORDS_FILE)) - before
    timing = read_json(out / TIMING_FILE, {"sessions": []})
    timing["sessions"].append({"episodes_played": played, "seconds": round(seconds, 1),
                               "backend": eval_cfg.backend, "workers": eval_cfg.workers})
    (out / TIMING_FILE).write_text(json.dumps(timing, indent=2) + "\n", encoding="utf-8")


def _run_experiments(cfg: ReproduceConfig, experiments: tuple[Experiment, ...], selected: set[str],
                     console: Console) -> None:
    backend = make_backend(cfg.backend, cfg.workers, cfg.address)
    missing = unavailable_methods([m for e in experiments for m in e.methods] + list(SEED_METHODS), cfg.checkpoints)
    folders = [cfg.out / e.name for e in experiments]
    for experiment in experiments:
        if experiment.name not in selected:
            continue
        methods = tuple(m for m in experiment.methods if m not in missing)
        for method in experiment.methods:
            if method in missing:
                console.print(f"reproduce: {experiment.name}: skipping {method}: {missing[method]}")
        if not methods:
            continue
        n = episodes_per_cell(cfg, experiment)
        reference = experiment.reference if experiment.reference in methods else None
        console.print(f"reproduce: {experiment.title}: {len(methods)} methods × {len(experiment.levels)} levels × "
                      f"{n} episodes")
        eval_cfg = EvalConfig(methods=methods, levels=experiment.levels, episodes=n, seed=cfg.seed,
                              out=cfg.out / experiment.name, workers=cfg.workers, traces=experiment.traces,
                              reference=reference, backend=cfg.backend, address=cfg.address,
                              checkpoints={m: p for m, p in cfg.checkpoints.items() if m in methods})
        _timed_evaluate(eval_cfg, backend, console, sources=folders)
    if "seeds" in selected:
        n = episodes_per_cell(cfg, EXPERIMENTS[0])
        for method, seed, path in seed_runs(cfg):
            if path.is_dir():
                console.print(f"reproduce: seeds: {method} seed {seed} ({path}) on L4 × {n} episodes")
                _timed_evaluate(EvalConfig(methods=(method,), levels=("L4",), episodes=n, seed=cfg.seed,
                                           out=cfg.out / "seeds" / path.name, workers=cfg.workers,
                                           backend=cfg.backend, address=cfg.address, checkpoints={method: path}),
                                backend, console)
    if "fig4" in selected and cfg.figures:
        figure4(cfg, missing, console)

def _record_session(cfg: ReproduceConfig, seconds: float) -> None:
    run = read_json(cfg.out / RUN_FILE, {"sessions": []})
    provenance = artifacts.provenance()
    checkpoints = {}
    for method in (m for m in METHODS if METHODS[m].needs_checkpoint):
        path = Path(cfg.checkpoints.get(method) or METHODS[method].default_checkpoint)
        checkpoints[method] = show_path(path) + ("" if path.is_dir() else " (missing)")
    run["sessions"].append({"command": provenance["command"], "git_commit": provenance["git_commit"],
                            "versions": versions.environment(), "created": provenance["created"],
                            "wall_s": round(seconds, 1), "cpu_count": multiprocessing.cpu_count(),
                            "backend": cfg.backend, "workers": cfg.workers, "checkpoints": checkpoints,
                            "config": jsonable(asdict(cfg))})
    (cfg.out / RUN_FILE).write_text(json.dumps(run, indent=2) + "\n", encoding="utf-8")


def reproduce(cfg: ReproduceConfig, experiments: tuple[Experiment, ...] = EXPERIMENTS,
              console: Console | None = None) -> Path:
    """Run the selected experiments (missing episodes only) unless ``render_only``, then write REPORT.md."""
    console = console or Console(stderr=True)
    if cfg.episodes is not None and cfg.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {cfg.episodes}")
    selected = selected_steps(cfg, experiments)
    out = Path(cfg.out)
    if cfg.render_only:
        if not out.is_dir():
            raise FileNotFoundError(f"{out} holds no results; run `swingrl reproduce --out {out}` first")
    else:
        out.mkdir(parents=True, exist_ok=True)
        with locked(out, "swingrl reproduce"):
            start = time.perf_counter()
            try:
                _run_experiments(cfg, experiments, selected, console)
            finally:  # an interrupted session's cost counts too
                _record_session(cfg, time.perf_counter() - start)
    report = out / REPORT_FILE
    report.write_text(render_report(cfg, experiments), encoding="utf-8")
    return report


def main(cfg: ReproduceConfig) -> int:
    code, report = run_resumable("reproduce", cfg.out, lambda: reproduce(cfg))
    if code:
        return code
    print(f"wrote {report}")
    return 0
