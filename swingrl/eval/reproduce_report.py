"""`swingrl reproduce`'s ``REPORT.md``: a rendering of the records on disk only, beside the paper's numbers
(:mod:`swingrl.eval.paper_numbers`). Each experiment's ``section`` names its renderer here; the seeds, the
figures and the run's provenance follow."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

from swingrl.agents.methods import METHODS
from swingrl.eval import paper_numbers as paper
from swingrl.eval.experiments import (BEYOND_PAPER, EXPERIMENTS, FIG3_FILE, FIG3_METHODS, FIG4_DIR, RUN_FILE,
                                      SEED_METHODS, TIMING_FILE, Experiment, ReproduceConfig, episodes_per_cell,
                                      not_available, read_json, seed_runs, show_path, unavailable_methods)
from swingrl.eval.metrics import (RECORDS_FILE, TRACES_FILE, Comparison, EpisodeRecord, Summary, compare,
                                  load_records, load_traces, summarize)
from swingrl.eval.report import (OUTCOME_CAPTION, energy_figure, millijoule, outcome_table, percent,
                                 percent_interval, readable, seat_time)
from swingrl.levels import LEVELS, get_level, level_title
from swingrl.sim.config import EnvConfig

Cell = Summary | str  # a summary, or why there is none


class _Results:
    """The records of OUT, read once per folder, as summaries and comparisons of complete cells."""

    def __init__(self, cfg: ReproduceConfig, missing: dict[str, str]):
        self.cfg, self.missing, self._records = cfg, missing, {}

    def records(self, folder: str) -> dict:
        if folder not in self._records:
            self._records[folder] = load_records(self.cfg.out / folder / RECORDS_FILE)
        return self._records[folder]

    def played(self, folder: str, method: str, level: str, n: int) -> list[EpisodeRecord] | str:
        name = get_level(level).name
        stored = self.records(folder)
        keys = [(method, name, self.cfg.seed, e) for e in range(n)]
        found = [stored[k] for k in keys if k in stored]
        if len(found) == n:
            return found
        if method in self.missing:
            return not_available(method)
        return "not run" if not found else f"incomplete: {len(found)} of {n} episodes"

    def cell(self, folder: str, method: str, level: str, n: int) -> Cell:
        played = self.played(folder, method, level, n)
        return played if isinstance(played, str) else summarize(played)

    def comparison(self, folder: str, a: str, b: str, level: str, n: int) -> Comparison | None:
        ra, rb = self.played(folder, a, level, n), self.played(folder, b, level, n)
        return None if isinstance(ra, str) or isinstance(rb, str) else compare(ra, rb)


def _p(value: float | None, decimals: int = 1) -> str:
    return "–" if value is None else f"{value:.{decimals}f}"


def _with_ci(s: Summary, strict: bool) -> str:
    rate, ci = (s.sr_strict, s.sr_strict_ci) if strict else (s.sr_broad, s.sr_broad_ci)
    return f"{percent(rate)} {percent_interval(ci)}"


def _inside(s: Summary, paper_pct: float | None, strict: bool = True) -> str:
    if paper_pct is None:
        return "–"
    lo, hi = s.sr_strict_ci if strict else s.sr_broad_ci
    return "yes" if lo - 1e-9 <= paper_pct / 100 <= hi + 1e-9 else "no"


def _comparison_text(c: Comparison | None) -> str:
    if c is None:
        return "–"
    return (f"{100 * c.sr_strict_diff:+.1f} {percent_interval(c.sr_strict_diff_ci)}, {c.a_only}/{c.b_only}, "
            f"p = {c.mcnemar_p:.3g}")


def _table2(res: _Results, experiment: Experiment, n: int) -> list[str]:
    levels = experiment.levels
    lines = [f"## {experiment.title}", "",
             f"{n} paired episodes per level (episodes 0–{n - 1}, seed {res.cfg.seed}); paper: 256. Each metric: "
             "ours, then the paper's (`·` separates them; – where the paper has no such row). SR with 95 % Wilson "
             "intervals; θ_s and E averaged over every control step, failures included; t_seat: median [IQR] over "
             "strict successes (not in the paper).", "",
             "| Method | Metric | " + " | ".join(level_title(lv) for lv in levels) + " |",
             "|---|---|" + "---|" * len(levels)]
    for method in experiment.methods:
        cells = [res.cell(experiment.name, method, lv, n) for lv in levels]
        papers = [paper.TABLE_II.get((method, lv)) for lv in levels]
        has_paper = any(papers)

        def row(metric: str, ours, theirs=None) -> str:
            values = []
            for c, pc in zip(cells, papers):
                text = ours(c) if isinstance(c, Summary) else (c if metric.startswith("SR_s / SR_b") else "–")
                if theirs is not None and has_paper:
                    text += f" · {theirs(pc) if pc else '–'}"
                values.append(text)
            return f"| {method if metric.startswith('SR_s / SR_b') else ''} | {metric} | " + " | ".join(values) + " |"

        paper_suffix = " · paper" if has_paper else ""
        lines.append(row(f"SR_s / SR_b (%){paper_suffix}", lambda s: f"{percent(s.sr_strict)} / {percent(s.sr_broad)}",
                         lambda pc: f"{_p(pc.sr_strict)} / {_p(pc.sr_broad)}"))
        lines.append(row("95 % CI SR_s; SR_b (%)", lambda s: f"{percent_interval(s.sr_strict_ci)}; {percent_interval(s.sr_broad_ci)}"))
        if has_paper:
            lines.append(row("paper SR_s in our CI", lambda s: _inside(s, paper.TABLE_II.get((method, s.level)).sr_strict)
                             if paper.TABLE_II.get((method, s.level)) else "–"))
        lines.append(row(f"θ_s (°){paper_suffix}", lambda s: readable(math.degrees(s.swing_angle), 2),
                         lambda pc: _p(pc.swing_angle_deg, 2)))
        lines.append(row(f"E (mJ){paper_suffix}", lambda s: millijoule(s.swing_energy),
                         lambda pc: readable(pc.swing_energy_mj, 1) if pc.swing_energy_mj < 100
                         else f"{pc.swing_energy_mj:.0f}"))
        lines.append(row("t_seat (s)", seat_time))
    lines += ["", *_comparisons(res, experiment, n)]
    return lines


def _comparisons(res: _Results, experiment: Experiment, n: int) -> list[str]:
    ref = experiment.reference
    if ref is None:
        return []
    rows = [(lv, m, res.comparison(experiment.name, ref, m, lv, n)) for lv in experiment.levels
            for m in experiment.methods if m != ref]
    lines = [f"Paired comparison with {ref} by strict success on the same episodes: ΔSR_s = {ref} − other (%) with "
             "its 95 % Newcombe interval, discordant episodes (only ours / only other seats), exact McNemar p.", "",
             "| Level | other | ΔSR_s [95 % CI], discordant, McNemar p |", "|---|---|---|"]
    lines += [f"| {lv} | {m} | {_comparison_text(c) if c else 'not available (a side is not run)'} |"
              for lv, m, c in rows]
    return lines + [""]


def _ablation(res: _Results, experiment: Experiment, n: int, rows: list[tuple[str, str, str, str]],
              numbers: dict, note: str) -> list[str]:
    """Table III style: a row per (setting, variant) with ours beside the paper's SR_s, SR_b, θ_s."""
    lines = [f"## {experiment.title}", "", f"{n} paired episodes per setting (paper: {experiment.episodes}). {note}",
             "", "| Setting | Variant | SR_s ours [95 % CI] | SR_s paper | paper in CI | SR_b ours [95 % CI] | "
                 "SR_b paper | θ_s (°) ours | θ_s paper | vs ours: ΔSR_s [CI], discordant, McNemar p |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for setting, variant, method, level in rows:
        pc = numbers.get((method, get_level(level).name))
        c = res.cell(experiment.name, method, level, n)
        ref = experiment.reference
        comparison = ("–" if ref is None or method == ref
                      else _comparison_text(res.comparison(experiment.name, ref, method, level, n)))
        if isinstance(c, Summary):
            ours = [_with_ci(c, True), _p(pc and pc.sr_strict), _inside(c, pc and pc.sr_strict), _with_ci(c, False),
                    _p(pc and pc.sr_broad), readable(math.degrees(c.swing_angle), 2), _p(pc and pc.swing_angle_deg, 2)]
        else:
            ours = [c, _p(pc and pc.sr_strict), "–", "–", _p(pc and pc.sr_broad), "–", _p(pc and pc.swing_angle_deg, 2)]
        lines.append(f"| {setting} | {variant} | " + " | ".join(ours) + f" | {comparison} |")
    return lines + [""]


def _table3a(res, e, n):
    rows = [(level_title(lv), METHODS[m].label, m, lv) for lv in e.levels for m in e.methods]
    return _ablation(res, e, n, rows, paper.TABLE_IIIA, "w/o residual = SwingRL with its residual off: the prior on "
                     "SwingRL's own world model (swingrl-no-residual); "
                     "w/o curriculum = SwingRL trained with `--no-curriculum`.")


def _table3b(res, e, n):
    def setting(level: str) -> str:
        lv = get_level(level)
        return f"d = {100 * lv.channel.delays[0]:.0f} ms, p = {lv.channel.loss_rate[0]:g}"

    rows = [(setting(lv), METHODS[m].label, m, lv) for lv in e.levels for m in e.methods]
    return _ablation(res, e, n, rows, paper.TABLE_IIIB, "L4 with the per-episode delay (control periods of 0.1 s) "
                     "and the bursty loss rate pinned; w/o WM holds the newest received frame (swingrl-no-wm).")


def _table3c(res, e, n):
    def setting(level: str) -> str:
        lo, hi = get_level(level).wind_speed
        return f"{lo:g}–{hi:g} m/s" + (" (**beyond the paper**)" if get_level(level).name in BEYOND_PAPER else "")

    rows = [(setting(lv), METHODS[m].label, m, lv) for lv in e.levels for m in e.methods]
    return _ablation(res, e, n, rows, paper.TABLE_IIIC, "L4 with only the mean-wind band changed (gusts on); the "
                     "8–10 m/s band is beyond the paper's table and has no paper numbers.")


def _table4(res: _Results, e: Experiment, n: int) -> list[str]:
    lines = [f"## {e.title}", "",
             f"{n} simulated episodes per cell on the rig proxy L5 (the paper: 20 trials on the physical rig, success "
             "judged by the operator, closest to our broad success SR_b). The paired test is on strict success.", "",
             "| Setting | Variant | SR_b ours [95 % CI] | SR_s ours [95 % CI] | paper SR (successes) | θ_s (°) ours | "
             "vs ours: ΔSR_s [CI], discordant, McNemar p |", "|---|---|---|---|---|---|---|"]
    for level in e.levels:
        lv = get_level(level)
        inj = lv.name.partition("injected_loss=")[2]
        setting = (f"p ≈ {lv.channel.loss_rate[0]:.2f} ({inj} injected)" if inj
                   else f"p ≈ {lv.channel.loss_rate[0]:.2f} (natural)")
        for method in e.methods:
            pc = paper.TABLE_IV.get((method, lv.name))
            theirs = f"{100 * pc.successes[0] / pc.successes[1]:.0f} ({pc.successes[0]}/{pc.successes[1]})" if pc else "–"
            c = res.cell(e.name, method, level, n)
            comparison = "–" if method == e.reference else _comparison_text(res.comparison(e.name, e.reference, method,
                                                                                          level, n))
            ours = ([_with_ci(c, False), _with_ci(c, True)] if isinstance(c, Summary) else [c, "–"])
            theta = readable(math.degrees(c.swing_angle), 2) if isinstance(c, Summary) else "–"
            lines.append(f"| {setting} | {METHODS[method].label} | {' | '.join(ours)} | {theirs} | {theta} | "
                         f"{comparison} |")
    return lines + [""]


def _cells_by_level(res: _Results, e: Experiment, n: int, intro: str) -> list[str]:
    """A beyond-the-paper section: ``intro``, a row per (level, method), how the episodes ended, the paired tests."""
    lines = [f"## {e.title}", "",
             intro + f"{n} paired episodes per level; SR with 95 % Wilson intervals; θ_s and E averaged over every "
                     "control step, failures included; t_seat: median [IQR] over strict successes.", "",
             "| Level | Method | SR_s [95 % CI] | SR_b [95 % CI] | θ_s (°) | E (mJ) | t_seat (s) |",
             "|---|---|---|---|---|---|---|"]
    summaries = []
    for level in e.levels:
        for method in e.methods:
            c = res.cell(e.name, method, level, n)
            if isinstance(c, Summary):
                summaries.append(c)
                lines.append(f"| {level_title(level)} | {method} | {_with_ci(c, True)} | {_with_ci(c, False)} | "
                             f"{readable(math.degrees(c.swing_angle), 2)} | {millijoule(c.swing_energy)} | "
                             f"{seat_time(c)} |")
            else:
                lines.append(f"| {level_title(level)} | {method} | {c} | – | – | – | – |")
    if summaries:
        lines += ["", OUTCOME_CAPTION, "", outcome_table(summaries).rstrip("\n")]
    return lines + ["", *_comparisons(res, e, n)]


def _storm(res: _Results, e: Experiment, n: int) -> list[str]:
    """Beyond the paper: each method on L6 (30 s) and L6:horizon=60, and how its episodes ended."""
    storm = LEVELS["L6"]
    longer = [get_level(lv) for lv in e.levels if get_level(lv).horizon]
    default = EnvConfig().episode_steps * EnvConfig().control_dt  # s
    intro = ("**Not in the paper**, and no paper numbers exist for it: L6 is L4's system and camera channel in "
             f"{storm.wind_speed[0]:g}–{storm.wind_speed[1]:g} m/s of mean wind with IEC 61400-1 Kaimal turbulence "
             f"of intensity {storm.turbulence[0]:g}–{storm.turbulence[1]:g} on top of the paper's gust drift (the "
             "model and its tests: `docs/storm.md`). "
             + "".join(f"`{lv.name}` plays the same episodes for {lv.horizon:g} s instead of {default:g} s. "
                       for lv in longer))
    return _cells_by_level(res, e, n, intro)


def _descent(res: _Results, e: Experiment, n: int) -> list[str]:
    """Beyond the paper: swingrl-descent beside swingrl and prior-wm on every level, with the pin-contact endings
    counted in pairs (how often each side alone ended so)."""
    intro = ("**Not in the paper.** swingrl-descent is SwingRL trained on through a third curriculum stage (L4 → L6 "
             "Storm) whose actor also outputs a descent command c ∈ (0, 1). After 3 s of waiting below the "
             "approach height, G holds the payload 5 mm above the pins and lets c start one committed descent "
             "only while the estimate, its height from the end effector's kinematics, forecast at constant "
             "velocity over 0.4 s, keeps the payload within the clearance less a 2.5 mm margin "
             "(`docs/storm.md`). ")
    lines = _cells_by_level(res, e, n, intro)
    lines += ["Pin-contact endings in pairs: episodes that seated after touching a pin first (broad_only) or ended "
              f"resting on a pin, {e.reference} against each other method on the same episodes (only {e.reference} "
              "/ only other, exact McNemar p). A timed-out episode's contacts are not recorded.", "",
              "| Level | other | broad_only | resting_on_pin | either |", "|---|---|---|---|---|"]
    for level in e.levels:
        mine = res.played(e.name, e.reference, level, n)
        for method in e.methods:
            theirs = res.played(e.name, method, level, n)
            if method == e.reference:
                continue
            if isinstance(mine, str) or isinstance(theirs, str):
                lines.append(f"| {level} | {method} | not available | – | – |")
                continue
            cells = [_paired_counts(mine, theirs, test) for test in (_broad_only, _resting, _pin_ending)]
            lines.append(f"| {level} | {method} | " + " | ".join(cells) + " |")
    return lines + [""]


def _broad_only(r: EpisodeRecord) -> bool:
    return r.success_broad and not r.success_strict


def _resting(r: EpisodeRecord) -> bool:
    return r.failure == "resting_on_pin"


def _pin_ending(r: EpisodeRecord) -> bool:
    return _broad_only(r) or _resting(r)


def _paired_counts(a: list[EpisodeRecord], b: list[EpisodeRecord], test) -> str:
    """``count a / count b (only a / only b, McNemar p)`` of the episodes where ``test`` holds."""
    from scipy.stats import binomtest

    by_b = {(r.seed, r.episode): r for r in b}
    pairs = [(test(r), test(by_b[(r.seed, r.episode)])) for r in a]
    only_a, only_b = sum(x and not y for x, y in pairs), sum(y and not x for x, y in pairs)
    p = binomtest(only_a, only_a + only_b).pvalue if only_a + only_b else 1.0
    return (f"{sum(x for x, _ in pairs)} / {sum(y for _, y in pairs)} ({only_a} / {only_b}, p = {p:.2g})")


_RENDERERS = {"table2": _table2, "table3a": _table3a, "table3b": _table3b, "table3c": _table3c, "table4": _table4,
              "storm": _storm, "descent": _descent}


def _shipped_seed(method: str, checkpoints: dict[str, Path]) -> str:
    path = checkpoints.get(method) or METHODS[method].default_checkpoint
    meta = read_json(Path(path) / "metadata.json", {}) if path else {}
    return str(meta.get("seed", "?"))


def _seeds(res: _Results, n: int) -> list[str]:
    cfg = res.cfg
    lines = ["## Seeds", "",
             f"L4 of every training seed, {n} paired episodes each: the shipped checkpoint (Table II's row) and the "
             "extra seeds found under the seeds folder, then mean ± sample std across the seeds found (θ_s, E: "
             "mean over every control step; t_seat: median over strict successes).", "",
             "| Method | seed | SR_s (%) | SR_b (%) | θ_s (°) | E (mJ) | t_seat (s) |", "|---|---|---|---|---|---|---|"]
    commands, missing = [], []
    for method in SEED_METHODS:
        found: list[tuple[str, Summary]] = []
        untrained = []  # seeds with no artifact yet: the sweep command below trains them
        shipped = res.cell("table2", method, "L4", n)
        if isinstance(shipped, Summary):
            found.append((f"{_shipped_seed(method, cfg.checkpoints)} (shipped)", shipped))
        for m, seed, path in seed_runs(cfg):
            if m != method:
                continue
            stored = load_records(cfg.out / "seeds" / path.name / RECORDS_FILE)
            keys = [(method, "L4", cfg.seed, e) for e in range(n)]
            if path.is_dir() and all(k in stored for k in keys):
                found.append((str(seed), summarize([stored[k] for k in keys])))
            else:
                missing.append(f"{method} seed {seed} "
                               f"({'not evaluated' if path.is_dir() else 'no artifact at ' + show_path(path)})")
                if not path.is_dir():
                    untrained.append(str(seed))
        if untrained:
            base = METHODS[method].starts_from  # its runs start from that method's stage-2 checkpoints
            init = f" --init-from 'runs/sweep/{base}_s{{seed}}/checkpoint_at_stage2'" if base else ""
            commands.append(f"swingrl sweep --train.method {method} --seeds {' '.join(untrained)} --out runs/sweep{init} "
                            f"--publish {show_path(cfg.seeds_dir)}")
        metrics = [(lambda s: 100 * s.sr_strict, 1), (lambda s: 100 * s.sr_broad, 1),
                   (lambda s: math.degrees(s.swing_angle), 2), (lambda s: 1e3 * s.swing_energy, 1),
                   (lambda s: s.time_to_seat, 1)]
        for label, s in found:
            values = [get(s) for get, _ in metrics]
            lines.append(f"| {method} | {label} | " + " | ".join("–" if v is None else f"{v:.{d}f}"
                                                                 for v, (_, d) in zip(values, metrics)) + " |")
        if len(found) > 1:
            spread = []
            for get, d in metrics:
                values = [get(s) for _, s in found if get(s) is not None]
                spread.append(f"{statistics.mean(values):.{d}f} ± {statistics.stdev(values):.{d}f}"
                              if len(values) > 1 else "–")
            lines.append(f"| **{method}** | **mean ± std ({len(found)} seeds)** | " + " | ".join(spread) + " |")
        elif not found:
            lines.append(f"| {method} | – | – | – | – | – | – |")
    if missing:
        lines += ["", "Missing: " + "; ".join(missing) + "."]
    if commands:
        lines += ["", "Train the missing seeds (each run publishes only its final artifact and metadata), then rerun "
                  "`swingrl reproduce`:", "", "```", *commands, "```"]
    return lines + [""]


def _figures(res: _Results, n: int, draw: bool) -> list[str]:
    cfg = res.cfg
    lines = ["## Fig. 3: swing energy over time", ""]
    traces = [t for t in load_traces(cfg.out / "table2" / TRACES_FILE).values() if t.episode < n and t.seed == cfg.seed]
    methods = tuple(m for m in FIG3_METHODS if any(t.method == m for t in traces))
    levels = tuple(lv for lv in EXPERIMENTS[0].levels if any(t.level == lv for t in traces))
    if methods and levels:
        if draw:
            energy_figure([t for t in traces if t.method in methods], methods, levels).savefig(cfg.out / FIG3_FILE,
                                                                                             dpi=150)
        lines += [f"![Fig. 3]({FIG3_FILE})", "",
                  f"Mean swing energy of the running episodes of {', '.join(methods)} per level (episodes 0–{n - 1}); "
                  "dots mark episode ends."]
    else:
        lines.append("Not drawn: Table II has no traces yet (run the table2 experiment).")
    lines += ["", "## Fig. 4 counterpart: one L5 episode per method", ""]
    status = read_json(cfg.out / FIG4_DIR / "status.json", None)
    if status is None:
        lines.append("Not rendered (run the fig4 step).")
    elif not status.get("rendered"):
        lines.append(f"Not rendered: {status.get('reason')}. The rest of the report is complete.")
    else:
        lines += [f"![Fig. 4]({FIG4_DIR}/strip.png)", "",
                  f"{status['level']} episode {status['episode']} (seed {status['seed']}): ten uniformly time-sampled "
                  "frames per method; the right column is the swing envelope, the payload's horizontal offset from "
                  "the end-effector over the episode (light to dark in time, red rings at the frames shown).", "",
                  "| Method | outcome | steps | max swing offset (mm) |", "|---|---|---|---|"]
        lines += [f"| {m} | {v['outcome']} | {v['steps']} | {v['max_swing_offset_mm']} |"
                  for m, v in status["methods"].items()]
    return lines + [""]


def _provenance(cfg: ReproduceConfig, experiments: tuple[Experiment, ...]) -> list[str]:
    run = read_json(cfg.out / RUN_FILE, {"sessions": []})
    lines = ["## Runs, wall time and versions", ""]
    if not run["sessions"]:
        return lines + ["No simulating session recorded in this folder.", ""]
    last = run["sessions"][-1]
    total = sum(s["wall_s"] for s in run["sessions"])
    lines += [f"Command (the last run into this folder): `{last['command']}`", "",
              f"Wall time: {total / 60:.1f} min over {len(run['sessions'])} run(s) "
              f"({', '.join(_minutes(s) for s in run['sessions'])} min), last on {last['cpu_count']} "
              f"CPUs ({last['versions'].get('cpu')}), backend {last['backend']}, workers {last['workers'] or 'all'}.",
              "", "| Experiment | episodes simulated | seconds |", "|---|---|---|"]
    folders = [e.name for e in experiments] + sorted(
        f"seeds/{p.name}" for p in (cfg.out / "seeds").glob("*") if p.is_dir())
    for name in folders:
        timing = read_json(cfg.out / name / TIMING_FILE, None)
        if timing:
            played = sum(s["episodes_played"] for s in timing["sessions"])
            seconds = sum(s["seconds"] for s in timing["sessions"])
            lines.append(f"| {name} | {played} | {seconds:.0f} |")
    lines += ["", f"Git commit: {last['git_commit']}; versions: "
              + ", ".join(f"{k} {v}" for k, v in last["versions"].items() if k != "cpu"), "",
              "Checkpoints: " + "; ".join(f"{m}: {p}" for m, p in last["checkpoints"].items()), ""]
    return lines


def _minutes(session: dict) -> str:
    return f"{session['wall_s'] / 60:.1f}"


def render_report(cfg: ReproduceConfig, experiments: tuple[Experiment, ...] = EXPERIMENTS,
                  draw_figures: bool = True) -> str:
    """REPORT.md from what OUT holds: records, timing, Fig. 4's status, and the paper's numbers. Simulates nothing."""
    missing = unavailable_methods([m for e in experiments for m in e.methods], cfg.checkpoints)
    res = _Results(cfg, missing)
    n_main = episodes_per_cell(cfg, experiments[0])
    lines = ["# SwingRL: reproduction of the paper's experiments (Sec. IV)", "",
             "Generated by `swingrl reproduce` from the per-episode records in this folder (re-render with "
             "`swingrl reproduce --render-only` with the same options). Our numbers come first, the paper's beside "
             "them; success rates carry 95 % Wilson intervals; paired comparisons use the same episodes for both "
             "methods (Newcombe interval, exact McNemar test).", ""]
    if missing:
        lines += ["Not available here: " + "; ".join(f"{m}, {not_available(m)}" for m in missing), ""]
    for experiment in experiments:
        lines += _RENDERERS[experiment.name](res, experiment, episodes_per_cell(cfg, experiment))
    lines += _seeds(res, n_main)
    lines += _figures(res, n_main, draw_figures)
    lines += _provenance(cfg, experiments)
    return "\n".join(lines).rstrip("\n") + "\n"

