"""Renderings of evaluation results: summary.json, the Table II-style summary.md, the swing-energy figure.

Summaries arrive in SI units (rad, J, fractions); this is the one place that converts to degrees, mJ and %.
`swingrl plot energy --results DIR --out fig.png` draws the paper's swing-energy comparison from the per-step
traces of `swingrl eval --traces`: one panel per level, one curve per method.

summary.json holds ``environment`` (the versions the numbers depend on, :func:`swingrl.versions.environment`),
``summaries`` (one row per method and level) and ``comparisons`` (one row per level and pair of methods).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Iterable, Literal

import numpy as np
import tyro

from swingrl.eval.metrics import TRACES_FILE, Comparison, EpisodeTrace, Summary, load_traces
from swingrl.levels import level_title


def summary_rows(summaries: Iterable[Summary]) -> list[dict]:
    """The summary.json rows: success rates as fractions with [lo, hi] Wilson intervals, θ_s in °, E in mJ, time
    to seat in s (median and [25th, 75th] percentiles over strict successes; null without any)."""
    return [dict(method=s.method, level=s.level, level_digest=s.level_digest, episodes=s.episodes,
                 sr_strict=s.sr_strict, sr_broad=s.sr_broad, sr_strict_ci=list(s.sr_strict_ci),
                 sr_broad_ci=list(s.sr_broad_ci), swing_angle_deg=math.degrees(s.swing_angle),
                 swing_energy_mj=1e3 * s.swing_energy, time_to_seat_median_s=s.time_to_seat,
                 time_to_seat_iqr_s=None if s.time_to_seat_iqr is None else list(s.time_to_seat_iqr),
                 outcomes=dict(s.outcomes))
            for s in summaries]


def comparison_rows(comparisons: Iterable[Comparison]) -> list[dict]:
    """The summary.json comparison rows: SR_s(a) − SR_s(b) as a fraction with its paired 95 % interval, the
    discordant pair counts and the exact McNemar p-value."""
    return [dict(level=c.level, method_a=c.method_a, method_b=c.method_b, episodes=c.episodes,
                 sr_strict_diff=c.sr_strict_diff, sr_strict_diff_ci=list(c.sr_strict_diff_ci), a_only=c.a_only,
                 b_only=c.b_only, mcnemar_p=c.mcnemar_p)
            for c in comparisons]


def _write_atomically(path: Path, text: str) -> None:
    """A kill while writing leaves the previous file, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_summary_json(summaries: Iterable[Summary], comparisons: Iterable[Comparison], environment: dict,
                       path: Path) -> None:
    document = dict(environment=environment, summaries=summary_rows(summaries),
                    comparisons=comparison_rows(comparisons))
    _write_atomically(path, json.dumps(document, indent=2) + "\n")


def percent(x: float) -> str:
    return f"{100 * x:.1f}"


def percent_interval(ci: tuple[float, float]) -> str:
    return f"[{percent(ci[0])}, {percent(ci[1])}]"


def seat_time(s: Summary) -> str:
    if s.time_to_seat is None:
        return "–"
    return f"{s.time_to_seat:.1f} [{s.time_to_seat_iqr[0]:.1f}, {s.time_to_seat_iqr[1]:.1f}]"


def readable(x: float, decimals: int) -> str:
    """Fixed decimals like the paper's table, but two significant digits where those would print as zero."""
    return f"{x:.{decimals}f}" if abs(x) >= 10**-decimals or x == 0 else f"{x:.2g}"


def millijoule(energy: float) -> str:
    mj = 1e3 * energy
    return readable(mj, 1) if mj < 100 else f"{mj:.0f}"


def markdown_table(summaries: Iterable[Summary], caption: str | None = None) -> str:
    """Table II of the paper: a block of rows per method, a column per level, in the order given."""
    summaries = list(summaries)
    methods = list(dict.fromkeys(s.method for s in summaries))
    levels = list(dict.fromkeys(s.level for s in summaries))
    cell = {(s.method, s.level): s for s in summaries}
    titles = [level_title(lv) for lv in levels]
    rows = [
        ("SR_s / SR_b (%)", lambda s: f"{percent(s.sr_strict)} / {percent(s.sr_broad)}"),
        ("95 % CI SR_s; SR_b (%)", lambda s: f"{percent_interval(s.sr_strict_ci)}; {percent_interval(s.sr_broad_ci)}"),
        ("θ_s (°)", lambda s: readable(math.degrees(s.swing_angle), 2)),
        ("E (mJ)", lambda s: millijoule(s.swing_energy)),
        ("t_seat (s), median [IQR]", seat_time),
    ]
    lines = ["| Method | Metric | " + " | ".join(titles) + " |", "|---|---|" + "---|" * len(levels)]
    for method in methods:
        for i, (metric, fmt) in enumerate(rows):
            values = [fmt(cell[method, lv]) if (method, lv) in cell else "–" for lv in levels]
            lines.append(f"| {method if i == 0 else ''} | {metric} | " + " | ".join(values) + " |")
    table = "\n".join(lines) + "\n"
    return table if caption is None else f"{caption}\n\n{table}"


def outcome_table(summaries: Iterable[Summary]) -> str:
    """How the episodes ended, counted per method and level: a row per cell, a column per outcome."""
    summaries = list(summaries)
    names = list(dict.fromkeys(k for s in summaries for k in s.outcomes))
    lines = ["| Method | Level | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    lines += [f"| {s.method} | {s.level} | " + " | ".join(str(s.outcomes.get(k, 0)) for k in names) + " |"
              for s in summaries]
    return "\n".join(lines) + "\n"


OUTCOME_CAPTION = ("How the episodes ended (counts): strict seating; broad_only, seated after touching a pin first; "
                    "or the failure that ended the episode.")


def comparison_table(comparisons: Iterable[Comparison]) -> str:
    """Paired comparisons, a row per level and pair of methods."""
    lines = ["| Level | A vs B | ΔSR_s = A − B (%) | 95 % CI (%) | only A / only B seats | McNemar p |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {c.level} | {c.method_a} vs {c.method_b} | {100 * c.sr_strict_diff:+.1f} | "
              f"{percent_interval(c.sr_strict_diff_ci)} | {c.a_only} / {c.b_only} | {c.mcnemar_p:.3g} |"
              for c in comparisons]
    return "\n".join(lines) + "\n"


_COMPARISON_CAPTION = ("Paired comparisons by strict success on the same episodes: 95 % CI by Newcombe's paired "
                       "square-and-add method, exact McNemar test on the discordant episodes.")


def write_summary_md(summaries: Iterable[Summary], comparisons: Iterable[Comparison], path: Path,
                     caption: str | None = None) -> None:
    comparisons, summaries = list(comparisons), list(summaries)
    text = markdown_table(summaries, caption) + f"\n{OUTCOME_CAPTION}\n\n{outcome_table(summaries)}"
    if comparisons:
        text += f"\n{_COMPARISON_CAPTION}\n\n{comparison_table(comparisons)}"
    _write_atomically(path, text)


# ---------------------------------------------------------------------------------------------- figures
def mean_energy_curve(traces: list[EpisodeTrace]) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and mean swing energy (J) over the episodes still running at each step.

    Averaging only over running episodes keeps a seated payload's final state from being carried forward as if
    the episode went on; where the episodes end is shown separately, by the end markers."""
    length = max(len(tr.swing_energy) for tr in traces)
    padded = np.full((len(traces), length), np.nan)
    for i, tr in enumerate(traces):
        padded[i, : len(tr.swing_energy)] = tr.swing_energy
    return traces[0].dt * np.arange(length), np.nanmean(padded, axis=0)


def energy_figure(traces: Iterable[EpisodeTrace], methods: tuple[str, ...] = (), levels: tuple[str, ...] = ()):
    """The swing-energy comparison: one panel per level, per method its mean energy over time (log scale) and a
    dot at each episode's end (its duration and final energy); the legend says which is which."""
    from matplotlib.figure import Figure  # the object API needs no display backend; savefig renders with Agg
    from matplotlib.lines import Line2D

    groups: dict[tuple[str, str], list[EpisodeTrace]] = {}
    for tr in sorted(traces, key=lambda t: t.key):
        groups.setdefault((tr.method, tr.level), []).append(tr)
    if not groups:
        raise ValueError("no traces to plot")
    available_methods = sorted({m for m, _ in groups})
    available_levels = sorted({lv for _, lv in groups})
    methods = tuple(methods) or tuple(available_methods)
    levels = tuple(levels) or tuple(available_levels)
    for asked, available, what in ((methods, available_methods, "method"), (levels, available_levels, "level")):
        missing = [x for x in asked if x not in available]
        if missing:
            raise ValueError(f"no traces for {what} {', '.join(missing)}; the traces have {', '.join(available)}")

    fig = Figure(figsize=(3.2 * len(levels), 3.0), layout="constrained")
    axes = fig.subplots(1, len(levels), sharey=True, squeeze=False)[0]
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    for ax, level in zip(axes, levels):
        for method in methods:
            episodes = groups.get((method, level))
            if not episodes:
                continue
            t, energy = mean_energy_curve(episodes)
            ax.plot(t, 1e3 * energy, color=colours[method], linewidth=1.5)
            ends_t = [tr.dt * (len(tr.swing_energy) - 1) for tr in episodes]
            ends_e = [1e3 * tr.swing_energy[-1] for tr in episodes]
            ax.scatter(ends_t, ends_e, color=colours[method], marker="o", s=10, alpha=0.35, linewidths=0)
        ax.set_yscale("log")
        ax.set_title(level_title(level), fontsize=9)
        ax.set_xlabel("time (s)")
        ax.grid(True, which="major", alpha=0.3)
    axes[0].set_ylabel("swing energy E (mJ)")
    handles = [Line2D([], [], color=colours[m], linewidth=1.5, label=m) for m in methods]
    handles += [Line2D([], [], color="0.3", linewidth=1.5, label="line: mean E of the running episodes"),
                Line2D([], [], color="0.3", marker="o", linestyle="", markersize=3, alpha=0.5,
                       label="dot: an episode's end (time, final E)")]
    axes[0].legend(handles=handles, fontsize=7)
    return fig


def plot_energy(traces: Iterable[EpisodeTrace], out: Path, methods: tuple[str, ...] = (),
                levels: tuple[str, ...] = ()) -> None:
    energy_figure(traces, methods, levels).savefig(out, dpi=150)


@dataclass(frozen=True)
class PlotConfig:
    """Figures from a results directory of `swingrl eval`."""

    kind: Annotated[Literal["energy"], tyro.conf.Positional]  # energy: swing-energy trajectories (needs --traces)
    results: Path  # the `swingrl eval --out` directory
    out: Path = Path("fig_energy.png")
    methods: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="(default: all in the traces)")] = ()
    """Methods to draw, in legend order."""
    levels: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="(default: all in the traces)")] = ()
    """Levels (panels) to draw."""


def plot_main(cfg: PlotConfig) -> int:
    path = cfg.results / TRACES_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; run `swingrl eval ... --out {cfg.results} --traces` first")
    plot_energy(load_traces(path).values(), cfg.out, cfg.methods, cfg.levels)
    print(f"wrote {cfg.out}")
    return 0
