"""`swingrl eval`: run methods × levels × paired episodes in parallel and store one record per episode.

Results are data first: ``OUT/episodes.jsonl`` gets one JSON line per finished episode, appended and flushed as
episodes finish (``OUT/traces.jsonl`` likewise with ``--traces``); ``summary.json`` and ``summary.md`` are
renderings of those records, written at the end. Because every episode is a pure function of its key
(method, level, seed, episode) and summaries are computed from records sorted by key, an interrupted run
(Ctrl-C, kill -9) is resumed by rerunning the same command: records already on disk are kept (a line cut
short by a kill is dropped), only the missing episodes run, and the summary equals an uninterrupted run's.

Each pool worker (one per core) holds one HoistEnv per level and builds a fresh agent per episode, so an
episode's result never depends on which episodes the same worker played before.
"""

from __future__ import annotations

import functools
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from swingrl.agents.base import Agent
from swingrl.eval.episodes import EpisodeSet, paired_episodes
from swingrl.eval.metrics import (RECORDS_FILE, TRACES_FILE, EpisodeRecord, EpisodeTrace, RecordKey, Summary,
                                   load_records, load_traces, summarize)
from swingrl.eval.report import markdown_table, write_summary_json, write_summary_md
from swingrl.levels import Level
from swingrl.sim.env import HoistEnv
from swingrl.sim.scenario import BENCHMARK_SEED, PAIRED_EPISODES

AgentFactory = Callable[[str, Level], Agent]  # (method name, level) -> a fresh agent; unknown name: ValueError


@dataclass(frozen=True)
class EvalConfig:
    """Which methods, levels and paired episodes to evaluate, and where the results go."""

    methods: tuple[str, ...] = ("pid", "mpc", "prior")  # names in swingrl.agents.methods
    levels: tuple[str, ...] = ("L0", "L1", "L2", "L3", "L4")
    episodes: int = PAIRED_EPISODES  # N: episodes per level
    first_episode: int = 0  # K: evaluate episodes K … K+N-1
    seed: int = BENCHMARK_SEED  # benchmark seed of the episode set
    out: Path = Path("results/eval")  # results directory; rerunning into the same one resumes
    workers: int | None = None  # processes; default: all cores (os.cpu_count())
    traces: bool = False  # also store per-step swing angle and energy (for `swingrl plot energy`)
    checkpoints: dict[str, Path] = field(default_factory=dict)
    """Artifact directory per learned method, e.g. ``--checkpoints prior-wm runs/wm``; default: the shipped ones.
    Use one results directory per checkpoint set: records are keyed by (method, level, seed, episode)."""


class EpisodeError(RuntimeError):
    """An episode failed in a worker (raised, or the worker died); the message names (method, level, episode)."""


@dataclass(frozen=True)
class EpisodeTask:
    method: str
    level: Level
    episode: int
    seed: int
    trace: bool

    @property
    def name(self) -> str:
        return f"{self.method} on {self.level.name}, episode {self.episode} (seed {self.seed})"


def default_factory(checkpoints: dict[str, Path] | None = None) -> AgentFactory:
    """The method registry (swingrl.agents.methods), imported only when no other factory is given."""
    return functools.partial(_registry_agent, dict(checkpoints or {}))


def _registry_agent(checkpoints: dict[str, Path], method: str, level: Level) -> Agent:
    from swingrl.agents.methods import make_agent

    return make_agent(method, level, checkpoints.get(method))


def run_episode(env: HoistEnv, agent: Agent, method: str, episode: int, seed: int,
                trace: bool = False) -> tuple[EpisodeRecord, EpisodeTrace | None]:
    """Play one paired episode to its end; θ_s and E are taken from ``info`` after every control step."""
    obs, info = env.reset(seed=seed, options={"episode": episode})
    agent.reset(obs)
    angles, energies = [info["swing_angle"]], [info["swing_energy"]]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        angles.append(info["swing_angle"])
        energies.append(info["swing_energy"])
        done = terminated or truncated
    level = env.level.name
    record = EpisodeRecord(
        method=method, level=level, episode=int(episode), seed=int(seed),
        success_strict=info["success_strict"], success_broad=info["success_broad"], failure=info["failure"],
        steps=len(angles) - 1, swing_angle_sum=math.fsum(angles[1:]), swing_energy_sum=math.fsum(energies[1:]),
    )
    if not trace:
        return record, None
    return record, EpisodeTrace(method=method, level=level, episode=int(episode), seed=int(seed),
                                dt=env.config.control_dt, swing_angle=tuple(angles), swing_energy=tuple(energies))


# ---------------------------------------------------------------------------------------------- pool workers
class _Worker:
    """Per-process state: the agent factory and one HoistEnv per level (building a MuJoCo batch is not free).

    While it plays an episode, a worker keeps the episode's name in ``playing_dir/<pid>``: a worker that dies
    (a segfault in native code, an OOM kill) cannot report, and this file is how the parent names its episode.
    """

    def __init__(self, factory: AgentFactory, playing_dir: Path):
        self.factory = factory
        self.envs: dict[Level, HoistEnv] = {}
        self.playing = playing_dir / str(os.getpid())

    def run(self, task: EpisodeTask) -> tuple[EpisodeRecord, EpisodeTrace | None]:
        self.playing.write_text(task.name)
        try:
            if task.level not in self.envs:
                self.envs[task.level] = HoistEnv(task.level)
            agent = self.factory(task.method, task.level)
            _one_torch_thread()
            return run_episode(self.envs[task.level], agent, task.method, task.episode, task.seed, task.trace)
        except Exception as err:  # re-raised with the episode's name; the parent stops the run
            raise EpisodeError(f"{task.name} failed: {type(err).__name__}: {err}\n"
                               f"--- worker traceback ---\n{traceback.format_exc()}") from None
        finally:
            self.playing.unlink(missing_ok=True)


def _one_torch_thread() -> None:
    """There is one worker per core already: if a learned agent has loaded torch, its intra-op thread pool would
    oversubscribe the cores."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


_worker: _Worker | None = None


def _init_worker(factory: AgentFactory, parent_pid: int, playing_dir: Path) -> None:
    global _worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops the pool
    threading.Thread(target=_exit_when_orphaned, args=(parent_pid,), daemon=True).start()
    _worker = _Worker(factory, playing_dir)


def _exit_when_orphaned(parent_pid: int) -> None:
    """A parent killed with -9 cannot stop its pool; without this its workers would wait on the queue forever."""
    while os.getppid() == parent_pid:
        time.sleep(1.0)
    os._exit(1)


def _run_task(task: EpisodeTask) -> tuple[EpisodeRecord, EpisodeTrace | None]:
    return _worker.run(task)


# ---------------------------------------------------------------------------------------------- JSON Lines
def _open_for_append(path: Path) -> TextIO:
    """Open for appending after cutting a partial last line, so the next record starts on a line of its own."""
    if path.exists():
        data = path.read_bytes()
        complete = data.rfind(b"\n") + 1
        if complete != len(data):
            os.truncate(path, complete)
    return open(path, "a", encoding="utf-8")


def _append(file: TextIO, obj: dict) -> None:
    file.write(json.dumps(obj) + "\n")
    file.flush()  # a kill -9 loses at most the line being written


# ---------------------------------------------------------------------------------------------- evaluation
def _episode_sets(cfg: EvalConfig) -> list[EpisodeSet]:
    sets = {}
    for name in cfg.levels:
        episode_set = paired_episodes(name, cfg.episodes, cfg.first_episode, cfg.seed)
        sets.setdefault(episode_set.level.name, episode_set)
    if not sets:
        raise ValueError("no levels given (e.g. --levels L0 L1)")
    return list(sets.values())


def evaluate(cfg: EvalConfig, factory: AgentFactory | None = None, console: Console | None = None) -> list[Summary]:
    """Run the missing episodes of ``cfg`` (all of them on a fresh ``out``), then write the summaries.

    Returns one Summary per (method, level), methods outer, in the order given."""
    methods = tuple(dict.fromkeys(cfg.methods))
    if not methods:
        raise ValueError("no methods given (e.g. --methods pid mpc prior)")
    sets = _episode_sets(cfg)
    if cfg.workers is not None and cfg.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    unused = sorted(set(cfg.checkpoints) - set(methods))
    if unused:
        raise ValueError(f"--checkpoints names methods that are not evaluated: {', '.join(unused)}")
    factory = factory or default_factory(cfg.checkpoints)
    for method in methods:  # unknown method names fail here, before any episode runs
        for episode_set in sets:
            factory(method, episode_set.level)

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    records = load_records(out / RECORDS_FILE)
    traced = set(load_traces(out / TRACES_FILE)) if cfg.traces else set()
    tasks, total = [], 0
    for method in methods:
        for episode_set in sets:
            for episode in episode_set.indices:
                key = (method, episode_set.level.name, episode_set.seed, episode)
                need_trace = cfg.traces and key not in traced
                total += 1
                if key not in records or need_trace:
                    tasks.append(EpisodeTask(method, episode_set.level, episode, episode_set.seed, need_trace))
    if tasks:
        _run(tasks, total, records, out, factory, cfg.workers or os.cpu_count() or 1, console or Console(stderr=True))

    summaries = [summarize(records[(m, s.level.name, s.seed, e)] for e in s.indices) for m in methods for s in sets]
    write_summary_json(summaries, out / "summary.json")
    write_summary_md(summaries, out / "summary.md", caption=_caption(sets[0]))
    return summaries


def _run(tasks: list[EpisodeTask], total: int, records: dict[RecordKey, EpisodeRecord], out: Path,
         factory: AgentFactory, workers: int, console: Console) -> None:
    """Play ``tasks`` on a process pool, appending each record (and trace) to disk the moment it arrives.

    A process pool executor rather than ``multiprocessing.Pool``: a worker that dies (segfault, OOM kill, a
    failing initializer) breaks the run with ``BrokenProcessPool`` instead of hanging it, and the run stops
    with an EpisodeError naming the episodes the pool's workers were playing."""
    context = multiprocessing.get_context("spawn")  # no fork of a parent that may hold torch/MuJoCo threads
    workers = min(workers, len(tasks))
    playing_dir = out / ".playing"
    shutil.rmtree(playing_dir, ignore_errors=True)
    playing_dir.mkdir()
    traces_file = _open_for_append(out / TRACES_FILE) if any(t.trace for t in tasks) else nullcontext()
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        TimeRemainingColumn(), console=console)
    with _open_for_append(out / RECORDS_FILE) as records_file, traces_file, progress, \
            ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                                initargs=(factory, os.getpid(), playing_dir)) as pool:
        bar = progress.add_task(f"eval → {out}", total=total, completed=total - len(tasks))
        futures = {pool.submit(_run_task, task) for task in tasks}
        try:
            for future in as_completed(futures):
                record, trace = future.result()
                futures.discard(future)  # the result is on disk once written below; hold no traces in memory
                # Trace before record: a kill in between leaves a trace whose episode reruns, never a lost trace.
                if trace is not None:
                    _append(traces_file, trace.to_json())
                if record.key not in records:
                    _append(records_file, record.to_json())
                    records[record.key] = record
                progress.advance(bar)
        except BrokenProcessPool:
            playing = _episodes_playing(playing_dir)
            raise EpisodeError(
                f"a worker process died (a crash in native code, or killed) while playing "
                f"{'; '.join(playing) or 'an episode'}" + (" (one of them died; --workers 1 tells which)"
                                                            if len(playing) > 1 else "")) from None
        except BaseException:  # an episode failed or Ctrl-C: drop the queued episodes, let running ones end
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            shutil.rmtree(playing_dir, ignore_errors=True)


def _episodes_playing(playing_dir: Path) -> list[str]:
    names = []
    for path in sorted(playing_dir.iterdir()):
        try:
            names.append(path.read_text())
        except FileNotFoundError:  # that worker finished its episode meanwhile
            pass
    return names


def _caption(episode_set: EpisodeSet) -> str:
    last = episode_set.first + episode_set.count - 1
    return (f"{episode_set.count} paired episodes per level (episodes {episode_set.first}–{last}, "
            f"seed {episode_set.seed}); θ_s and E averaged over every control step, failures included.")


def main(cfg: EvalConfig) -> int:
    try:
        summaries = evaluate(cfg)
    except EpisodeError as err:
        print(f"swingrl eval: error: {err}\nrecords finished so far are kept in {cfg.out}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\nswingrl eval: interrupted; records so far are kept in {cfg.out}. "
              "Rerun the same command to resume.", file=sys.stderr)
        return 130
    print(markdown_table(summaries))
    print(f"\nwrote {cfg.out / RECORDS_FILE}, summary.json, summary.md")
    return 0
