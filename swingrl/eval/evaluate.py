"""`swingrl eval`: run methods × levels × paired episodes in parallel and store one record per episode.

Results are data first: ``OUT/episodes.jsonl`` gets one JSON line per finished episode, appended and flushed as
episodes finish (``OUT/traces.jsonl`` likewise with ``--traces``); ``summary.json`` and ``summary.md`` are
renderings of those records, written at the end. Because every episode is a pure function of its key
(method, level, seed, episode) and summaries are computed from records sorted by key, an interrupted run
(Ctrl-C, kill -9) is resumed by rerunning the same command: records already on disk are kept (a line cut
short by a kill is dropped), only the missing episodes run, and the summary equals an uninterrupted run's.
A record also carries the digest of its level's fields: a record whose level was defined otherwise than the
level now evaluated under its name (a changed ladder, another variant) is an error, never reused. One run at a
time writes to a results directory (a lock on ``OUT/.lock``, released when the process ends, however it ends).

Episodes run on a backend (:mod:`swingrl.eval.backends`): the local process pool by default, or Ray tasks with
``--backend ray`` (``--address`` for an existing cluster). Each worker holds one HoistEnv per level and builds a
fresh agent per episode, so an episode's result never depends on which episodes the same worker played before,
nor on the backend: the records are the same either way.
"""

from __future__ import annotations

import functools
import itertools
import json
import signal
import sys
import threading
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Callable, Iterable

import tyro
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from swingrl import versions
from swingrl.artifacts import REPOSITORY_ROOT
from swingrl.agents.base import Agent
from swingrl.agents.methods import make_agent, method_names
from swingrl.eval.backends import (AgentFactory, Backend, BackendName, EpisodeError, EpisodeTask, make_backend,
                                   run_episode)
from swingrl.episodes import EpisodeSet, paired_episodes
from swingrl.eval.metrics import (RECORDS_FILE, TRACES_FILE, EpisodeRecord, RecordKey, Summary, compare,
                                   load_records, load_traces, summarize)
from swingrl.eval.report import write_summary_json, write_summary_md
from swingrl.levels import LEVEL_SPEC_HELP, Level, level_digest
from swingrl.options import MaybeInt, MaybeStr, shown_default
from swingrl.runfiles import RunLocked, append_line, locked, open_for_append
from swingrl.sim.config import EndEffectorName
from swingrl.episodes import BENCHMARK_SEED, PAIRED_EPISODES

__all__ = ["EvalConfig", "EpisodeError", "EpisodeTask", "RunLocked", "evaluate", "run_episode", "default_factory",
           "run_resumable"]

SHIPPED_SUMMARY = REPOSITORY_ROOT / "docs" / "results" / "table2" / "summary.json"


@dataclass(frozen=True)
class EvalConfig:
    """Which methods, levels and paired episodes to evaluate, and where the results go."""

    methods: Annotated[tuple[str, ...], tyro.conf.arg(
        help=f"Methods to evaluate, in table order; one of: {', '.join(method_names())}.")] = ("pid", "mpc", "prior")
    levels: Annotated[tuple[str, ...], tyro.conf.arg(help=f"Levels to evaluate: {LEVEL_SPEC_HELP}")] = (
        "L0", "L1", "L2", "L3", "L4")
    episodes: int = PAIRED_EPISODES
    """N: paired episodes per level (>= 1)."""
    first_episode: int = 0
    """K: evaluate episodes K … K+N-1 (>= 0)."""
    seed: int = BENCHMARK_SEED
    """Benchmark seed of the episode set (>= 0)."""
    out: Path = Path("results/eval")
    """Results directory; rerunning into the same one resumes."""
    workers: MaybeInt = None
    """Processes (>= 1); default: all cores (os.cpu_count())."""
    traces: bool = False
    """Also store per-step swing angle and energy (for `swingrl plot energy`)."""
    reference: MaybeStr = None
    """Compare every other method with this one (paired, per level); default: every pair of methods."""
    checkpoints: Annotated[dict[str, Path], tyro.conf.arg(help_behavior_hint="(default: the shipped ones)")] = field(
        default_factory=dict)
    """Artifact directory per learned method, e.g. `--checkpoints prior-wm runs/wm`; one --out per checkpoint set."""
    backend: BackendName = "local"
    """Where episodes run: local (a process pool of --workers) or ray (Ray tasks; needs `pip install -e .[ray]`)."""
    address: MaybeStr = None
    """--backend ray: the cluster to join (e.g. auto, ray://head:10001); default: start a local Ray instance with
    --workers CPUs."""
    adopt: Annotated[tuple[Path, ...], shown_default("none")] = ()
    """Results directories made with the same checkpoints whose records of these cells are copied instead of replayed
    (an episode is a pure function of its key; only records of the same key and level digest are taken)."""
    robot: EndEffectorName = "gantry"
    """What carries the payload: the ideal slide gantry or the KUKA LBR iiwa 14 arm (differential IK). Records
    carry it in their level digest, so one results directory never mixes the two."""


def default_factory(checkpoints: dict[str, Path] | None = None) -> AgentFactory:
    """The method registry (swingrl.agents.methods), with the checkpoints given per learned method."""
    return functools.partial(_registry_agent, dict(checkpoints or {}))


def _registry_agent(checkpoints: dict[str, Path], method: str, level: Level) -> Agent:
    return make_agent(method, level, checkpoints.get(method))


# ---------------------------------------------------------------------------------------------- evaluation
def _episode_sets(cfg: EvalConfig) -> list[EpisodeSet]:
    sets = {}
    for name in cfg.levels:
        episode_set = paired_episodes(name, cfg.episodes, cfg.first_episode, cfg.seed)
        sets.setdefault(episode_set.level.name, episode_set)
    if not sets:
        raise ValueError("no levels given (e.g. --levels L0 L1)")
    return list(sets.values())


def _check_numbers(cfg: EvalConfig) -> None:
    """Bad counts and indices are the user's to fix: say so before any worker starts, not in its traceback."""
    for flag, value, least in (("--episodes", cfg.episodes, 1), ("--first-episode", cfg.first_episode, 0),
                               ("--seed", cfg.seed, 0), ("--workers", cfg.workers, 1)):
        if value is not None and value < least:
            raise ValueError(f"{flag} must be >= {least}, got {value}")


def _stored(path: Path, load: Callable[[Path], dict], sets: list[EpisodeSet], robot: str = "gantry") -> dict:
    """The records (or traces) in ``path``, by key. One of a level name now defined otherwise (a changed ladder,
    another variant under the same name, another --robot) is not an episode of the level evaluated now: refuse to
    mix the two."""
    stored = load(path)
    digests = _digests(sets, robot)
    for item in stored.values():
        if item.level in digests and item.level_digest != digests[item.level]:
            raise ValueError(f"{path} holds episodes of {item.level} with level digest {item.level_digest}, but "
                             f"{item.level} is now defined otherwise or played with another --robot (digest "
                             f"{digests[item.level]}); evaluate "
                             "into another --out, or remove that level's lines to rerun them")
    return stored


def _digests(sets: list[EpisodeSet], robot: str) -> dict[str, str]:
    """The digest a record of each level must carry: the level's fields, and the robot when it is not the gantry."""
    return {s.level.name: level_digest(s.level, robot) for s in sets}


def adopt_records(cfg: EvalConfig, sources: Iterable[Path]) -> int:
    """Copy into ``cfg.out`` the records that ``cfg`` needs and other results directories already hold, line for
    line, so that the evaluation plays only the episodes none of them has; returns how many were copied.

    Sound because an episode is a pure function of its key and its level's definition: only records of the same
    key (method, level, seed, episode) and level digest (which names ``cfg.robot`` unless it is the gantry) are
    taken, the same digests ``evaluate`` then requires. The sources must have been made with the same checkpoints
    (one checkpoint set per results directory, as for ``--out``)."""
    sets = _episode_sets(cfg)
    digests = _digests(sets, cfg.robot)
    wanted = {(m, s.level.name, s.seed, e) for m in dict.fromkeys(cfg.methods) for s in sets for e in s.indices}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    have = set(load_records(out / RECORDS_FILE))
    adopted = []
    for source in sources:
        path = Path(source) / RECORDS_FILE
        if Path(source).resolve() == out.resolve() or not path.exists():
            continue
        for line in path.read_text(encoding="utf-8").splitlines(keepends=True):
            if not line.endswith("\n"):
                continue  # cut short by a kill
            record = EpisodeRecord.from_json(json.loads(line))
            if record.key in wanted and record.key not in have and record.level_digest == digests[record.level]:
                adopted.append(line)
                have.add(record.key)
    if adopted:
        with locked(out), open_for_append(out / RECORDS_FILE) as file:
            file.write("".join(adopted))
    return len(adopted)


def warn_on_other_versions(out: Path) -> None:
    """One line on stderr per summary (this run's earlier one, the shipped results) made with other versions of
    the numeric packages: records may then differ in the last bits, and a resumed run would mix them."""
    for path in dict.fromkeys(p.resolve() for p in (out / "summary.json", SHIPPED_SUMMARY) if p.exists()):
        try:
            recorded = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError:  # rewritten at the end of this run anyway
            continue
        if not isinstance(recorded, dict) or not isinstance(recorded.get("environment"), dict):
            continue  # written before summaries recorded versions
        differences = versions.numeric_differences(recorded["environment"])
        if differences:
            changes = ", ".join(f"{k} {old} (installed {new})" for k, (old, new) in differences.items())
            print(f"swingrl eval: warning: {path} was made with {changes}; records may differ", file=sys.stderr)


def evaluate(cfg: EvalConfig, factory: AgentFactory | None = None, console: Console | None = None,
             backend: Backend | None = None) -> list[Summary]:
    """Run the missing episodes of ``cfg`` (all of them on a fresh ``out``), then write the summaries.

    Episodes run on ``backend`` (default: the one ``cfg.backend`` names). Returns one Summary per (method,
    level), methods outer, in the order given."""
    methods = tuple(dict.fromkeys(cfg.methods))
    if not methods:
        raise ValueError("no methods given (e.g. --methods pid mpc prior)")
    if cfg.reference is not None and cfg.reference not in methods:
        raise ValueError(f"--reference {cfg.reference} is not among the evaluated methods {', '.join(methods)}")
    _check_numbers(cfg)
    sets = _episode_sets(cfg)
    unused = sorted(set(cfg.checkpoints) - set(methods))
    if unused:
        raise ValueError(f"--checkpoints names methods that are not evaluated: {', '.join(unused)}")
    backend = backend or make_backend(cfg.backend, cfg.workers, cfg.address)
    factory = factory or default_factory(cfg.checkpoints)
    for method in methods:  # unknown method names fail here, before any episode runs
        for episode_set in sets:
            factory(method, episode_set.level)

    out = Path(cfg.out)
    missing = [str(d) for d in cfg.adopt if not Path(d).is_dir()]
    if missing:
        raise ValueError(f"--adopt: no results directory {', '.join(missing)}")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.adopt:
        adopted = adopt_records(cfg, cfg.adopt)
        (console or Console(stderr=True)).print(f"adopted {adopted} records from {', '.join(map(str, cfg.adopt))}")
    with locked(out):
        warn_on_other_versions(out)
        return _evaluate_locked(cfg, methods, sets, out, factory, backend, console)


def _evaluate_locked(cfg: EvalConfig, methods: tuple[str, ...], sets: list[EpisodeSet], out: Path,
                     factory: AgentFactory, backend: Backend, console: Console | None) -> list[Summary]:
    records = _stored(out / RECORDS_FILE, load_records, sets, cfg.robot)
    traced = set(_stored(out / TRACES_FILE, load_traces, sets, cfg.robot)) if cfg.traces else set()
    tasks, total = [], 0
    for method in methods:
        for episode_set in sets:
            for episode in episode_set.indices:
                key = (method, episode_set.level.name, episode_set.seed, episode)
                need_trace = cfg.traces and key not in traced
                total += 1
                if key not in records or need_trace:
                    tasks.append(EpisodeTask(method, episode_set.level, episode, episode_set.seed, need_trace,
                                             cfg.robot))
    if tasks:
        _run(tasks, total, records, out, factory, backend, console or Console(stderr=True))

    def played(method: str, s: EpisodeSet) -> list[EpisodeRecord]:
        return [records[(method, s.level.name, s.seed, e)] for e in s.indices]

    summaries = [summarize(played(m, s)) for m in methods for s in sets]
    pairs = ([(m, cfg.reference) for m in methods if m != cfg.reference] if cfg.reference
             else list(itertools.combinations(methods, 2)))
    comparisons = [compare(played(a, s), played(b, s)) for s in sets for a, b in pairs]
    write_summary_json(summaries, comparisons, versions.environment(), out / "summary.json")
    write_summary_md(summaries, comparisons, out / "summary.md", caption=_caption(sets[0], cfg.robot))
    return summaries


def _run(tasks: list[EpisodeTask], total: int, records: dict[RecordKey, EpisodeRecord], out: Path,
         factory: AgentFactory, backend: Backend, console: Console) -> None:
    """Play ``tasks`` on ``backend``, appending each record (and trace) to disk the moment it arrives."""
    traces_file = open_for_append(out / TRACES_FILE) if any(t.trace for t in tasks) else nullcontext()
    progress = progress_bars(console)
    with open_for_append(out / RECORDS_FILE) as records_file, traces_file, progress, \
            backend.episodes(tasks, factory, out) as results:
        bar = progress.add_task(f"eval → {out}", total=total, completed=total - len(tasks))
        for record, trace in results:
            # Trace before record: a kill in between leaves a trace whose episode reruns, never a lost trace.
            if trace is not None:
                append_line(traces_file, trace.to_json())
            if record.key not in records:
                append_line(records_file, record.to_json())
                records[record.key] = record
            progress.advance(bar)


def progress_bars(console: Console) -> Progress:
    """Progress with counts and time left, for the commands that run for minutes."""
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=console)


def _caption(episode_set: EpisodeSet, robot: str = "gantry") -> str:
    last = episode_set.first + episode_set.count - 1
    arm = "" if robot == "gantry" else f"end-effector: {robot} arm; "
    return (f"{arm}{episode_set.count} paired episodes per level (episodes {episode_set.first}–{last}, "
            f"seed {episode_set.seed}); θ_s and E averaged over every control step, failures included; "
            "t_seat: time from the start to seating, median and interquartile range over strict successes.")


def run_resumable(command: str, out: Path, run: Callable[[], object]) -> tuple[int, object]:
    """(exit code, result) of a command that appends records to ``out`` (``swingrl eval``, ``swingrl reproduce``):
    a failed episode, a locked directory, Ctrl-C or SIGTERM becomes one line saying the records are kept, not a
    traceback; SIGTERM stops the run as Ctrl-C does (the worker pool shut down, nothing leaked)."""
    previous = signal.signal(signal.SIGTERM, _interrupt) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        return 0, run()
    except EpisodeError as err:
        print(f"swingrl {command}: error: {err}\nrecords finished so far are kept in {out}", file=sys.stderr)
        return 1, None
    except RunLocked as err:
        print(f"swingrl {command}: error: {err}", file=sys.stderr)
        return 2, None
    except KeyboardInterrupt:
        print(f"\nswingrl {command}: interrupted; records so far are kept in {out}. "
              "Rerun the same command to resume.", file=sys.stderr)
        return 130, None
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(cfg: EvalConfig) -> int:
    code, _ = run_resumable("eval", cfg.out, lambda: evaluate(cfg))
    if code:
        return code
    print((Path(cfg.out) / "summary.md").read_text(encoding="utf-8"), end="")
    print(f"\nwrote {cfg.out / RECORDS_FILE}, summary.json, summary.md")
    return 0
