"""What `swingrl reproduce` runs, as data: the experiments of the paper's Sec. IV (and two beyond it), the report
section each one renders, the run's settings, and which learned methods can run.

Each :class:`Experiment` is methods × levels (or level variants) × paired episodes into ``OUT/<name>/``, the method
the others are compared with, and its ``section`` of ``REPORT.md`` (``swingrl.eval.reproduce_report``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Iterable

import tyro

from swingrl.agents.methods import METHODS, SHIPPED_CHECKPOINTS, make_agent
from swingrl.eval.backends import BackendName
from swingrl.episodes import BENCHMARK_SEED
from swingrl.options import MaybeInt, MaybeStr, shown_default

QUICK_EPISODES = 16
REPORT_FILE = "REPORT.md"
RUN_FILE = "reproduce.json"  # OUT/: provenance and wall time of every session that simulated into OUT
TIMING_FILE = "timing.json"  # OUT/<experiment>/: episodes played and seconds, per session
FIG3_FILE = "fig3_energy.png"
FIG4_DIR = "fig4"  # OUT/fig4/: strip.png, status.json
FIG3_METHODS = ("pid", "mpc", "residual-rl", "swingrl")  # the four methods of the paper's Fig. 3 and Fig. 4
FIG4_LEVEL, FIG4_EPISODE = "L5", 0


@dataclass(frozen=True)
class Experiment:
    """One evaluation: ``methods`` × ``levels`` × ``episodes`` paired episodes into ``OUT/<name>/``."""

    name: str
    title: str
    methods: tuple[str, ...]
    levels: tuple[str, ...]
    episodes: int  # per cell in the full run (--quick: QUICK_EPISODES)
    reference: str | None = None  # paired McNemar: the reference against every other method, per level
    traces: bool = False


_BANDS = ((0, 2), (2, 4), (4, 6), (6, 8), (8, 10))
BEYOND_PAPER = {"L4:wind=8-10"}  # levels the report marks as beyond the paper
EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment("table2", "Table II: baseline comparison",
               ("pid", "mpc", "residual-rl", "swingrl", "prior", "prior-wm"), ("L0", "L1", "L2", "L3", "L4"), 256,
               reference="swingrl", traces=True),
    Experiment("table3a", "Table III (a): residual and curriculum",
               ("swingrl", "swingrl-no-residual", "swingrl-no-curriculum"), ("L1", "L2", "L3", "L4"), 256,
               reference="swingrl"),
    Experiment("table3b", "Table III (b): world model under pinned delay and loss", ("swingrl", "swingrl-no-wm"),
               tuple(f"L4:delay={d},loss={p}" for d in (1, 2) for p in (0.3, 0.5)), 256, reference="swingrl"),
    Experiment("table3c", "Table III (c): mean-wind bands", ("swingrl",),
               tuple(f"L4:wind={lo}-{hi}" for lo, hi in _BANDS), 128),
    Experiment("table4", "Table IV counterpart: the rig proxy L5", ("swingrl", "swingrl-no-wm"),
               ("L5", "L5:injected_loss=0.3", "L5:injected_loss=0.5"), 256, reference="swingrl"),
    # Beyond the paper: not one of its experiments, and no paper numbers beside it.
    Experiment("storm", "Beyond the paper: L6 Storm",
               ("pid", "mpc", "prior", "prior-wm", "residual-rl", "swingrl"), ("L6", "L6:horizon=60"), 256,
               reference="prior-wm"),
    Experiment("descent", "Beyond the paper: swingrl-descent, a SwingRL that decides when to descend",
               ("prior-wm", "swingrl", "swingrl-descent"), ("L0", "L1", "L2", "L3", "L4", "L5", "L6"), 256,
               reference="swingrl-descent"),
)
EXTRA_STEPS = ("seeds", "fig4")  # selectable with --experiments besides the evaluations above
SEED_METHODS = tuple(name for name, s in METHODS.items() if s.seeds)  # trained with extra seeds (MethodSpec.seeds)


@dataclass(frozen=True)
class ReproduceConfig:
    """Run every experiment of the paper from the shipped checkpoints and write OUT/REPORT.md."""

    out: Path = Path("results")
    """Results directory: one folder per experiment, REPORT.md; rerunning into the same one resumes."""
    quick: bool = False
    """16 paired episodes per cell instead of 256 (128 for the wind bands): the same report in minutes."""
    episodes: MaybeInt = None
    """Paired episodes per cell for every experiment (overrides --quick and the table's counts; tests)."""
    experiments: Annotated[tuple[str, ...], tyro.conf.arg(
        help="Run only these steps (default all): " + ", ".join([e.name for e in EXPERIMENTS] + list(EXTRA_STEPS))
             + ". The report still shows every table, the others as not run.", help_behavior_hint="")] = ()
    render_only: bool = False
    """Rewrite REPORT.md (and Fig. 3) from the records on disk; simulate nothing."""
    workers: MaybeInt = None
    """Processes (>= 1), or local Ray CPUs with --backend ray; default: all cores."""
    backend: BackendName = "local"
    """Where episodes run: local (process pool) or ray (`pip install -e .[ray]`)."""
    address: MaybeStr = None
    """--backend ray: the cluster to join (e.g. auto); default a local Ray instance."""
    seeds_dir: Annotated[Path, shown_default("the shipped checkpoints/seeds")] = SHIPPED_CHECKPOINTS / "seeds"
    """Extra training seeds, as <stem>_s<seed>/ artifact folders (swingrl_s1, residual_rl_s2, …)."""
    extra_seeds: tuple[int, ...] = (1, 2)
    """The seeds expected beside the shipped one (3 seeds in all: mean ± std across seeds)."""
    figures: bool = True
    """Render Fig. 4's frame strip (needs OSMesa); --no-figures skips it."""
    seed: int = BENCHMARK_SEED
    """Benchmark seed of the paired episode sets."""
    checkpoints: Annotated[dict[str, Path], shown_default("the shipped ones")] = field(default_factory=dict)
    """Artifact directory per learned method; one OUT per checkpoint set."""


def episodes_per_cell(cfg: ReproduceConfig, experiment: Experiment) -> int:
    if cfg.episodes is not None:
        return cfg.episodes
    return QUICK_EPISODES if cfg.quick else experiment.episodes


def selected_steps(cfg: ReproduceConfig, experiments: tuple[Experiment, ...]) -> set[str]:
    names = [e.name for e in experiments] + list(EXTRA_STEPS)
    unknown = [n for n in cfg.experiments if n not in names]
    if unknown:
        raise ValueError(f"--experiments: unknown {', '.join(unknown)}; valid are {', '.join(names)}")
    return set(cfg.experiments or names)


# ---------------------------------------------------------------------------------------------- availability
def unavailable_methods(methods: Iterable[str], checkpoints: dict[str, Path]) -> dict[str, str]:
    """{method: why it cannot run} for the learned methods whose checkpoint is missing or does not load."""
    missing = {}
    for method in dict.fromkeys(methods):
        if not METHODS[method].needs_checkpoint:
            continue
        try:
            make_agent(method, "L4", checkpoints.get(method))
        except (ValueError, FileNotFoundError) as err:
            missing[method] = str(err)
    return missing


def not_available(method: str) -> str:
    return f"not available (no shipped checkpoint: train with `{METHODS[method].train_command or 'swingrl train'}`)"


def seed_runs(cfg: ReproduceConfig) -> list[tuple[str, int, Path]]:
    """(method, seed, artifact folder) of every expected extra seed, found or not."""
    return [(method, s, cfg.seeds_dir / f"{METHODS[method].artifact}_s{s}") for method in SEED_METHODS
            for s in cfg.extra_seeds]

def read_json(path: Path, default):
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else default



def show_path(path: Path) -> str:
    """A path relative to the repository (or the working directory) where it lies below it."""
    path = Path(path).resolve()
    for base in (SHIPPED_CHECKPOINTS.parent, Path.cwd()):
        try:
            return str(path.relative_to(base))
        except ValueError:
            continue
    return str(path)


