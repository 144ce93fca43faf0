"""`swingrl sweep`: one `swingrl train` run per seed, on this machine or as Ray tasks, each publishing its artifact.

    swingrl sweep --train.method swingrl --seeds 1 2 --out runs/sweep --publish checkpoints/seeds
    swingrl sweep --train.method residual-rl --seeds 1 2 --out runs/sweep \\
        --init-from 'runs/sweep/swingrl_s{seed}/checkpoint_at_stage2' --publish checkpoints/seeds
    swingrl sweep ... --backend ray [--address auto]

Every run is :func:`swingrl.rl.train.train` with the sweep's ``--train.*`` options and its own ``seed`` and
``out`` (``OUT/<method>_s<seed>``; rerunning the sweep resumes unfinished runs from their checkpoint and skips
finished ones). A finished run's small final artifact (``policy/``: weights, normalisation, config and metadata
with the command, commit and versions) is what comes back, and ``--publish DIR`` copies it to
``DIR/<stem>_s<seed>`` (``swingrl_s1``, ``residual_rl_s2``), where `swingrl reproduce --seeds-dir DIR` finds it.
On Ray the run's files stay on the worker that trained it; only the artifact's bytes travel to this process.

Locally, runs go one after another by default: a run already uses ``--train.threads`` MuJoCo threads, and on two
cores two runs at once would only share them; ``--workers N`` runs N at a time in separate processes.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from swingrl.agents.methods import METHODS
from swingrl.eval.backends import BackendName, init_ray, make_backend
from swingrl.options import MaybePath, MaybeStr
from swingrl.rl import checkpoint
from swingrl.rl.train import CHECKPOINT_DIR, POLICY_DIR, TrainConfig, TrainingError, train



@dataclass(frozen=True)
class SweepConfig:
    """Train one run per seed with the same options."""

    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds; each run is OUT/<method>_s<seed>."""
    out: Path = Path("runs/sweep")
    """Folder of the runs; rerunning resumes unfinished runs and skips finished ones."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """The options of every run (its --train.out and --train.seed are set per run)."""
    init_from: MaybeStr = None
    """A stage-2 checkpoint per run, with {seed} for the run's seed (Residual-RL from SwingRL's stage 1)."""
    publish: MaybePath = None
    """Copy each finished run's artifact to PUBLISH/<stem>_s<seed> (e.g. checkpoints/seeds)."""
    backend: BackendName = "local"
    """local: runs in this machine's processes; ray: one Ray task per run (`pip install -e .[ray]`)."""
    address: MaybeStr = None
    """--backend ray: the cluster to join (e.g. auto); default a local Ray instance."""
    workers: int = 1
    """local: runs at a time (each in its own process when > 1)."""


def run_config(cfg: SweepConfig, seed: int) -> TrainConfig:
    """The TrainConfig of the sweep's run with ``seed``: its own out, resumed if it has a checkpoint (or a complete
    one that a kill while checkpointing left beside it)."""
    out = cfg.out / f"{cfg.train.method}_s{seed}"
    resume = checkpoint.resumable(out / CHECKPOINT_DIR)
    init_from = None if resume or cfg.init_from is None else Path(cfg.init_from.format(seed=seed))
    return dataclasses.replace(cfg.train, seed=seed, out=out, resume=resume, init_from=init_from)


def _finished(run: TrainConfig) -> bool:
    """Whether the run has trained its whole schedule (a run stopped by --max-iterations writes a policy too)."""
    metadata = run.out / POLICY_DIR / "metadata.json"
    try:
        return bool(json.loads(metadata.read_text(encoding="utf-8")).get("finished"))
    except (FileNotFoundError, json.JSONDecodeError):
        return False


def train_run(run: TrainConfig) -> dict[str, bytes]:
    """Train (or resume, or skip a finished) run; returns its final artifact as {file name: bytes} (the policy
    folder holds the run's validation log too, as the shipped checkpoints do)."""
    if not _finished(run):
        train(run)
    return {path.name: path.read_bytes() for path in sorted((run.out / POLICY_DIR).iterdir()) if path.is_file()}


def _publish(cfg: SweepConfig, seed: int, files: dict[str, bytes]) -> Path | None:
    if cfg.publish is None:
        return None
    target = cfg.publish / f"{METHODS[cfg.train.method].artifact}_s{seed}"  # beside the shipped artifact's name
    target.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (target / name).write_bytes(data)
    return target


def sweep(cfg: SweepConfig) -> dict[int, Path | None]:
    """Run every seed; returns {seed: published artifact folder (None without --publish)}."""
    seeds = tuple(dict.fromkeys(cfg.seeds))
    if not seeds:
        raise ValueError("no seeds given (e.g. --seeds 0 1 2)")
    if cfg.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    make_backend(cfg.backend, cfg.workers, cfg.address)  # a bad backend or a missing Ray fails before training
    runs = {seed: run_config(cfg, seed) for seed in seeds}
    published = {}
    if cfg.backend == "ray":
        ray = init_ray(cfg.address, None if cfg.address else cfg.workers * cfg.train.threads)
        task = ray.remote(num_cpus=cfg.train.threads, max_retries=0)(train_run)
        pending = {task.remote(run): seed for seed, run in runs.items()}
        while pending:
            (done,), _ = ray.wait(list(pending), num_returns=1)
            seed = pending.pop(done)
            published[seed] = _publish(cfg, seed, ray.get(done))
            print(f"sweep: seed {seed} finished" + (f", published to {published[seed]}" if published[seed] else ""))
    elif cfg.workers == 1:
        for seed, run in runs.items():
            published[seed] = _publish(cfg, seed, train_run(run))
            print(f"sweep: seed {seed} finished" + (f", published to {published[seed]}" if published[seed] else ""))
    else:
        with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(train_run, run): seed for seed, run in runs.items()}
            for future in as_completed(futures):
                seed = futures[future]
                published[seed] = _publish(cfg, seed, future.result())
                print(f"sweep: seed {seed} finished" + (f", published to {published[seed]}" if published[seed] else ""))
    return published


def main(cfg: SweepConfig) -> int:
    try:
        sweep(cfg)
    except TrainingError as err:
        print(f"swingrl sweep: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nswingrl sweep: interrupted; rerun the same command to resume the runs in {cfg.out}", file=sys.stderr)
        return 130
    return 0
