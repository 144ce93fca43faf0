"""`swingrl rig trials`: the paper's Table IV through the wire, beside the same trials played in process.

Every trial is one episode of the rig's proxy level (L5, with the injected bursty loss of its row) played by the
simulated rig (``swingrl rig sim``) against the exported controller (``swingrl rig serve``), two processes over
loopback Zenoh on a shared, optionally accelerated rig clock (:func:`swingrl.rig.simrig.run_trial`). Each trial's
MCAP log goes to ``OUT/logs/``, its judged result to one JSON line of ``OUT/trials.jsonl`` (the benchmark's strict
rule within 30 s, and the paper's operator rule: seated within 60 s), and the same episode played in process by
the same bundle's controller (no wire, no clock) to ``OUT/in_process.jsonl``. ``OUT/REPORT.md`` sets both beside
Table IV with 95 % Wilson intervals and names the episodes where the wire changed the outcome.

The loop through the wire is the in-process loop only on a machine that keeps the rig clock: each trial record
carries the fraction of its steps whose command came late (``late_command_fraction``) and of its ticks that ran
before their step's inputs had arrived (``late_input_fraction``). Where either, over the run, exceeds
``CLOCK_TOLERANCE`` (1 %), the machine did not keep the ×k clock: ``REPORT.md`` says so in its first lines, is not
titled Table IV, and names a lower ``--time-scale`` to rerun with; the command says so on stderr too.

Trials use benchmark episodes ``first_episode`` … (reporting only: nothing is tuned on them). An interrupted run
resumes: a trial already in the records is not played again; one ``swingrl rig trials`` at a time writes to OUT.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from swingrl.episodes import BENCHMARK_SEED
from swingrl.options import MaybePath
from swingrl.runfiles import append_line, locked, open_for_append
from swingrl.eval.metrics import wilson_interval
from swingrl.eval.paper_numbers import TABLE_IV
from swingrl.rig.bundle import export, load_bundle
from swingrl.rig.log import read_log
from swingrl.rig.simrig import play_in_process, rig_level, run_trial
from swingrl.rig.transport import load_config
from swingrl.sim.core import validate_episode

TRIALS_FILE = "trials.jsonl"
IN_PROCESS_FILE = "in_process.jsonl"
REPORT_FILE = "REPORT.md"
CLOCK_TOLERANCE = 0.01  # a run with more late commands or ticks before their inputs (fraction of steps) than this
# did not keep its clock: its rates are not the in-process loop's through a wire, nor Table IV's


@dataclass(frozen=True)
class TrialsConfig:
    out: Path = Path("results/rig_trials")
    """Results directory: trials.jsonl, in_process.jsonl, logs/, bundles/, REPORT.md."""
    trials: int = 20
    """Trials per method and loss (the paper ran 20)."""
    injected_loss: tuple[float, ...] = (0.0, 0.3, 0.5)
    """Bursty loss injected on top of L5's natural ~0.03: one row of Table IV each."""
    methods: tuple[str, ...] = ("swingrl", "swingrl-no-wm")
    """Learned methods, exported to OUT/bundles/ (their shipped checkpoints)."""
    first_episode: int = 0
    """Trial i plays benchmark episode first_episode + i of L5 (seed 0)."""
    time_scale: float = 10.0
    """Rig seconds per wall second on both sides (1 = real time)."""
    logs: bool = True
    """Write each trial's MCAP log to OUT/logs/."""
    zenoh_config_controller: MaybePath = None
    """The controller process's --zenoh-config (`swingrl rig secure`'s controller.json5)."""
    zenoh_config_rig: MaybePath = None
    """The simulated rig process's --zenoh-config (`swingrl rig secure`'s rig.json5)."""
    protocol: Literal["tcp", "tls"] = "tcp"
    """The loopback link between the two processes (tls with `swingrl rig secure`'s configurations)."""
    insecure: bool = False
    """Passed to both processes (their links stay on loopback, which needs no TLS)."""

    def __post_init__(self):
        if self.trials < 1:
            raise ValueError(f"--trials must be at least 1, got {self.trials}")
        if not self.methods:
            raise ValueError("--methods needs at least one method")
        if not self.time_scale > 0:
            raise ValueError(f"--time-scale must be positive, got {self.time_scale}")
        validate_episode(self.first_episode, "--first-episode")
        for loss in self.injected_loss:
            rig_level("L5", loss)  # a bad loss is one line, before any trial


def _key(record: dict) -> tuple[str, float, int]:
    return record["method"], float(record["injected_loss"]), int(record["episode"])


def _read(path: Path) -> dict[tuple, dict]:
    """The records of a JSON-lines file that ``open_for_append`` opened (so a partial last line is cut)."""
    with open(path, encoding="utf-8") as f:
        return {_key(record): record for record in map(json.loads, filter(str.strip, f))}


def _log_path(cfg: TrialsConfig, method: str, loss: float, episode: int) -> Path:
    return cfg.out / "logs" / f"{method}_loss{loss:g}_ep{episode}.mcap"


def _bundle(cfg: TrialsConfig, method: str) -> Path:
    """The method's bundle in OUT/bundles/ (exported once; a damaged one is refused by load_bundle)."""
    directory = cfg.out / "bundles" / method
    if not directory.exists():
        export(method, directory)
    load_bundle(directory)
    return directory


def run(cfg: TrialsConfig, progress=print) -> Path:
    for flag, path in (("--zenoh-config-controller", cfg.zenoh_config_controller),
                       ("--zenoh-config-rig", cfg.zenoh_config_rig)):
        if path is not None:
            load_config(path, flag)  # a bad file is one line, before any trial
    cfg.out.mkdir(parents=True, exist_ok=True)
    with locked(cfg.out, "swingrl rig trials"), open_for_append(cfg.out / TRIALS_FILE) as wire_file, \
            open_for_append(cfg.out / IN_PROCESS_FILE) as local_file:  # a kill mid-line: that line is cut
        wire, local = _read(cfg.out / TRIALS_FILE), _read(cfg.out / IN_PROCESS_FILE)
        for method in cfg.methods:
            bundle = _bundle(cfg, method)
            for loss in cfg.injected_loss:
                for episode in range(cfg.first_episode, cfg.first_episode + cfg.trials):
                    key = (method, float(loss), episode)
                    if key not in local:
                        result = play_in_process(load_bundle(bundle).make_agent(), "L5", episode, BENCHMARK_SEED, loss)
                        result.pop("executed"), result.pop("observation_age")
                        local[key] = {"method": method, "injected_loss": float(loss), "episode": episode, **result}
                        append_line(local_file, local[key])
                    if key not in wire:
                        log = _log_path(cfg, *key) if cfg.logs else None
                        if log is not None:
                            log.parent.mkdir(exist_ok=True)
                            log.unlink(missing_ok=True)  # a trial cut short left a partial log
                        started = time.monotonic()
                        result = run_trial(bundle, "L5", episode, loss, cfg.time_scale, log,
                                           (cfg.zenoh_config_controller, cfg.zenoh_config_rig), cfg.protocol,
                                           cfg.insecure)
                        wire[key] = {**result, "method": method, "injected_loss": float(loss), "episode": episode,
                                     "wall_seconds": round(time.monotonic() - started, 3),
                                     "late_inputs": late_inputs(log) if log is not None else None}
                        wire[key].update(clock_fractions(wire[key]))
                        append_line(wire_file, wire[key])
                        progress(f"{method} loss {loss:g} episode {episode}: strict {wire[key]['strict']}, "
                                 f"seated within 60 s {wire[key]['seated_60s']} "
                                 f"(in process {local[key]['strict']}, {local[key]['seated_60s']})")
        for key, record in wire.items():  # records made before late inputs were counted: from their logs
            if record.get("late_inputs") is None and _log_path(cfg, *key).is_file():
                record["late_inputs"] = late_inputs(_log_path(cfg, *key))
            record.update(clock_fractions(record))
        report = cfg.out / REPORT_FILE
        report.write_text(render_report(cfg, wire, local), encoding="utf-8")
    return report


def _missed(record: dict) -> int:
    """Steps of a wire trial whose command missed its control period (the rig executed the one it held)."""
    return record["commands"]["late"] + record["commands"]["missing"]


def _steps(record: dict) -> int:
    return record["commands"]["on_time"] + record["commands"]["late"] + record["commands"]["missing"]


def clock_fractions(record: dict) -> dict:
    """A wire trial's share of steps with a late command and of ticks before their inputs (None: not counted)."""
    steps = max(_steps(record), 1)
    late = record.get("late_inputs")
    return {"late_command_fraction": round(_missed(record) / steps, 6),
            "late_input_fraction": None if late is None else round(late / steps, 6)}


def clock_kept(records: list[dict]) -> tuple[bool, float, float | None]:
    """Whether a run kept its clock (both fractions, over all its steps, within ``CLOCK_TOLERANCE``; the inputs'
    unknown without logs), with the two fractions."""
    steps = max(sum(_steps(r) for r in records), 1)
    commands = sum(_missed(r) for r in records) / steps
    counted = all(r.get("late_inputs") is not None for r in records)
    inputs = sum(r["late_inputs"] for r in records) / steps if counted else None
    return commands <= CLOCK_TOLERANCE and (inputs is None or inputs <= CLOCK_TOLERANCE), commands, inputs


def late_inputs(log_path: Path) -> int:
    """Ticks of a wire trial that ran before their step's inputs had arrived, its proprioception or its context
    (the rig's streams travel on separate keys and may arrive in any order; the simulated rig publishes each step
    half a period ahead of its tick), from the trial's MCAP log."""
    run = read_log(log_path)
    trial = max(t["trial"] for t in run.ticks)
    dt = run.runtime.control_dt
    late = 0
    for t in run.ticks:
        if t["trial"] != trial or t["mode"] not in ("run", "hold"):
            continue
        due = t["start"] + t["tick"] * dt
        late += not all(any(i["kind"] == kind and abs(i["message"]["stamp"] - due) < 0.5 * dt for i in t["inputs"])
                        for kind in ("proprio", "context"))
    return late


def _rate(records: list[dict], key: str) -> str:
    k, n = sum(bool(r[key]) for r in records), len(records)
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} ({100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}])"


def _percent(fraction: float | None) -> str:
    return "not counted (no logs)" if fraction is None else f"{100 * fraction:.1f} %"


def clock_verdict(cfg: TrialsConfig, records: list[dict]) -> list[str]:
    """The report's first lines: its title, and whether the machine kept the rig clock (module docstring)."""
    kept, commands, inputs = clock_kept(records)
    measured = (f"{_percent(commands)} of the steps had a late command and {_percent(inputs)} of the ticks ran "
                f"before their step's inputs (threshold {100 * CLOCK_TOLERANCE:g} % each)")
    if kept:
        return ["# Table IV through the wire", "", f"The machine kept the ×{cfg.time_scale:g} rig clock: {measured}."]
    lower = (f"a lower `--time-scale` (e.g. `--time-scale {max(cfg.time_scale / 4, 1.0):g}`)" if cfg.time_scale > 1
             else "the controller on a core of its own at real-time priority (`swingrl rig serve --priority`)")
    return [f"# Not Table IV: this machine did not keep the ×{cfg.time_scale:g} rig clock", "",
            f"**The machine did not keep the ×{cfg.time_scale:g} rig clock**: {measured}. Each such step adds a "
            "period of delay the loop in process (and the paper's rig) did not have, so the rates below are this "
            "machine's under load, not Table IV through the wire. Rerun on an idle machine or with "
            f"{lower}, into a fresh `--out`."]


def render_report(cfg: TrialsConfig, wire: dict, local: dict) -> str:
    shown = [wire[k] for k in ((m, float(x), e) for m in cfg.methods for x in cfg.injected_loss
                               for e in range(cfg.first_episode, cfg.first_episode + cfg.trials))
             if k in wire and k in local]
    lines = [
        *clock_verdict(cfg, shown),
        "",
        f"`swingrl rig trials --trials {cfg.trials} --injected-loss {' '.join(f'{x:g}' for x in cfg.injected_loss)}"
        f" --methods {' '.join(cfg.methods)} --first-episode {cfg.first_episode} --time-scale {cfg.time_scale:g}`",
        "",
        "Each trial: L5 benchmark episode (seed 0) with the row's injected bursty loss, the exported controller",
        "(`swingrl rig serve`) and the simulated rig (`swingrl rig sim`) as separate processes over loopback Zenoh,",
        f"the rig clock accelerated ×{cfg.time_scale:g}. *Strict*: the benchmark's rule (seated without a premature",
        "pin contact, within 30 s); *seated ≤ 60 s*: the paper's operator rule (Table IV). *In process*: the same",
        "episode and controller stepped in one process. Rates with 95 % Wilson intervals. The paper's column is the",
        "physical rig (20 trials, operator-judged), not the same episodes.",
        "",
        "| injected loss | method | wire: strict | wire: seated ≤ 60 s | in process: strict | in process: seated ≤ 60 s"
        " | paper (rig) | episodes the wire changed (strict), with their late commands | clock: late commands, "
        "ticks before inputs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for loss in cfg.injected_loss:
        level = rig_level("L5", loss).name
        for method in cfg.methods:
            keys = [(method, float(loss), e) for e in range(cfg.first_episode, cfg.first_episode + cfg.trials)]
            keys = [k for k in keys if k in wire and k in local]
            if not keys:
                continue
            w, p = [wire[k] for k in keys], [local[k] for k in keys]
            flips = [f"{k[2]} ({_missed(wire[k])} late commands, {wire[k].get('late_inputs', '?')} late inputs)"
                     for k in keys if bool(wire[k]["strict"]) != bool(local[k]["strict"])]
            paper = TABLE_IV.get((method, level))
            paper_text = f"{paper.successes[0]}/{paper.successes[1]}" if paper and paper.successes else "–"
            _, commands, inputs = clock_kept(w)
            lines.append(f"| {loss:g} | {method} | {_rate(w, 'strict')} | {_rate(w, 'seated_60s')} | "
                         f"{_rate(p, 'strict')} | {_rate(p, 'seated_60s')} | {paper_text} | "
                         f"{len(flips)}{': ' + ', '.join(map(str, flips)) if flips else ''} | "
                         f"{_percent(commands)}, {_percent(inputs)} |")
    late = sum(_missed(r) for r in wire.values())
    steps = sum(r["commands"]["on_time"] + r["commands"]["late"] + r["commands"]["missing"] for r in wire.values())
    inputs = sum(r.get("late_inputs") or 0 for r in wire.values())
    lines += ["", f"Over the wire, {late} of {steps} steps had a command that missed its control period (the rig "
                  "then executes the one it holds: one period more delay), and "
                  f"{inputs} ticks ran before their step's inputs had arrived (the controller then sees the "
                  "previous step's proprioception or context, or the newest packet one period older). Either "
                  "changes the commands from that step on, and the swing's chaos can change the outcome; with "
                  "neither, the commands equal the in-process ones bit for bit "
                  "(tests/test_rig_wire.py)."]
    return "\n".join(lines) + "\n"


def main(cfg: TrialsConfig) -> int:
    report = run(cfg)
    text = report.read_text(encoding="utf-8")
    print(text)
    print(f"wrote {cfg.out / TRIALS_FILE}, {cfg.out / IN_PROCESS_FILE}, {report}")
    if text.startswith("# Not Table IV"):
        print(f"swingrl rig trials: {text.splitlines()[2].replace('**', '')}", file=sys.stderr)
    return 0
