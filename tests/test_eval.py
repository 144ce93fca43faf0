"""Evaluation harness: determinism, resume after interruption, metrics, summaries and the energy figure.

Uses scripted agents (not the method registry) so the harness is tested on its own: ``descent`` centres the
end-effector and lowers the payload (seats on L0 in ~2 s), ``hover`` does nothing (times out), ``crash`` raises,
``die`` kills its worker process.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import tyro

from swingrl import cli, versions
from swingrl.eval import evaluate as evaluate_module
from swingrl.eval.episodes import paired_episodes
from swingrl.eval.evaluate import LOCK_FILE, EpisodeError, EvalConfig, RunLocked, evaluate, run_episode
from swingrl.eval.metrics import (RECORDS_FILE, TRACES_FILE, EpisodeRecord, load_records, load_traces, summarize,
                                  wilson_interval)
from swingrl.eval.report import PlotConfig, energy_figure, plot_main
from swingrl.levels import get_level, level_digest
from swingrl.sim.env import HoistEnv


class ScriptedAgent:
    def __init__(self, name: str):
        self.name = name

    def reset(self, obs: dict) -> None:
        self.steps = 0

    def act(self, obs: dict) -> np.ndarray:
        self.steps += 1
        if self.name == "crash" and self.steps == 3:
            raise RuntimeError("scripted failure")
        if self.name == "die" and self.steps == 3:
            os._exit(3)  # as a segfault in native code would: no exception, no report
        if self.name == "hover":
            return np.zeros(3)
        ee_offset = obs["proprio"][:2]
        return np.array([-ee_offset[0], -ee_offset[1], -0.1])


def scripted_factory(name: str, level) -> ScriptedAgent:
    if name not in ("descent", "hover", "crash", "die"):
        raise ValueError(f"unknown method {name!r}")
    return ScriptedAgent(name)


def broken_factory(name: str, level) -> ScriptedAgent:
    """Agents that crash at once: a run that plays any episode with them fails."""
    return ScriptedAgent("crash") if name in ("descent", "hover") else scripted_factory(name, level)


CFG = EvalConfig(methods=("descent", "hover"), levels=("L0", "L1"), episodes=3, first_episode=2, workers=2)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run with traces."""
    out = tmp_path_factory.mktemp("reference")
    summaries = evaluate(EvalConfig(**{**CFG.__dict__, "out": out, "traces": True}), factory=scripted_factory)
    return out, summaries


def _config(out, **changes) -> EvalConfig:
    return EvalConfig(**{**CFG.__dict__, "out": out, **changes})


@pytest.fixture(autouse=True)
def no_shipped_summary(monkeypatch, tmp_path_factory):
    """Runs here compare versions with their own summaries only, not with the repository's shipped results."""
    monkeypatch.setattr(evaluate_module, "SHIPPED_SUMMARY", tmp_path_factory.getbasetemp() / "no-shipped.json")


# ---------------------------------------------------------------------------------------------- metrics
def test_wilson_interval_known_values():
    z2 = 1.959963984540054**2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)), abs=1e-12)  # (0, 0.27753)
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0), abs=1e-12)  # (0.72247, 1)
    assert wilson_interval(5, 10) == pytest.approx((0.236593, 0.763407), abs=1e-6)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_swing_metrics_pool_every_step():
    """θ_s and E weight every control step equally: a long episode counts more than a short one."""
    def rec(ep, steps, angle_sum, ok):
        return EpisodeRecord("m", "L1", ep, 0, ok, ok, None if ok else "timeout", steps, angle_sum, 2 * angle_sum,
                             0.1 * steps if ok else None, "0123456789ab")

    s = summarize([rec(1, 300, 30.0, False), rec(0, 100, 1.0, True)])
    assert s.swing_angle == pytest.approx(31.0 / 400)
    assert s.swing_energy == pytest.approx(62.0 / 400)
    assert (s.episodes, s.sr_strict, s.sr_broad) == (2, 0.5, 0.5)
    assert s == summarize([rec(0, 100, 1.0, True), rec(1, 300, 30.0, False)])


def test_episode_sets():
    s = paired_episodes("l1", count=4, first=10)
    assert (s.level.name, list(s.indices), s.seed) == ("L1", [10, 11, 12, 13], 0)
    with pytest.raises(ValueError):
        paired_episodes("L9")
    with pytest.raises(ValueError):
        paired_episodes("L0", count=0)


def test_reused_env_replays_an_episode_exactly():
    """Workers reuse one env per level, so an episode must not depend on what the env played before."""
    fresh = run_episode(HoistEnv("L1"), ScriptedAgent("descent"), "descent", episode=3, seed=0)[0]
    env = HoistEnv("L1")
    run_episode(env, ScriptedAgent("hover"), "hover", episode=0, seed=0)
    assert run_episode(env, ScriptedAgent("descent"), "descent", episode=3, seed=0)[0] == fresh


# ---------------------------------------------------------------------------------------------- runs
def test_two_runs_give_identical_records(reference, tmp_path):
    out, summaries = reference
    again = evaluate(_config(tmp_path, workers=1), factory=scripted_factory)  # other scheduling, same records
    assert again == summaries
    assert load_records(tmp_path / RECORDS_FILE) == load_records(out / RECORDS_FILE)
    assert (tmp_path / "summary.json").read_text() == (out / "summary.json").read_text()
    keys = sorted(load_records(out / RECORDS_FILE))
    assert keys == sorted((m, lv, 0, e) for m in CFG.methods for lv in CFG.levels for e in (2, 3, 4))
    outcomes = {(r.method, r.level): r.success_strict for r in load_records(out / RECORDS_FILE).values()}
    assert outcomes[("descent", "L0")] and not outcomes[("hover", "L0")]  # the fixture exercises both outcomes


def test_resume_after_interruption(reference, tmp_path):
    """A kill leaves k complete lines and a partial one; the rerun adds exactly the missing episodes."""
    out, _ = reference
    lines = (out / RECORDS_FILE).read_text().splitlines(keepends=True)
    (tmp_path / RECORDS_FILE).write_text("".join(lines[:4]) + lines[4][: len(lines[4]) // 2])
    evaluate(_config(tmp_path), factory=scripted_factory)
    resumed = (tmp_path / RECORDS_FILE).read_text().splitlines(keepends=True)
    assert resumed[:4] == lines[:4]
    assert len(resumed) == len(lines) and all(line.endswith("\n") for line in resumed)
    assert len({EpisodeRecord.from_json(json.loads(line)).key for line in resumed}) == len(lines)
    assert (tmp_path / "summary.json").read_text() == (out / "summary.json").read_text()
    assert (tmp_path / "summary.md").read_text() == (out / "summary.md").read_text()


def test_finished_run_plays_nothing(reference, tmp_path):
    out, summaries = reference
    shutil.copy(out / RECORDS_FILE, tmp_path / RECORDS_FILE)
    assert evaluate(_config(tmp_path), factory=broken_factory) == summaries  # any episode played would raise


def test_traces_are_added_without_rewriting_records(reference, tmp_path):
    """A run resumed with --traces replays episodes for their traces only; the records stay as they were."""
    out, summaries = reference
    shutil.copy(out / RECORDS_FILE, tmp_path / RECORDS_FILE)
    assert evaluate(_config(tmp_path, traces=True), factory=scripted_factory) == summaries
    assert (tmp_path / RECORDS_FILE).read_text() == (out / RECORDS_FILE).read_text()
    assert load_traces(tmp_path / TRACES_FILE) == load_traces(out / TRACES_FILE)


@pytest.mark.parametrize("method, message", [
    ("crash", r"crash on L0, episode 0 \(seed 0\) failed: RuntimeError: scripted"),  # the agent raises
    ("die", r"worker process died .* while playing die on L0, episode 0 \(seed 0\)$"),  # the worker vanishes
])
def test_a_failing_episode_is_named_and_finished_records_are_kept(tmp_path, method, message):
    cfg = EvalConfig(methods=("descent", method), levels=("L0",), episodes=2, out=tmp_path, workers=1)
    with pytest.raises(EpisodeError, match=message):
        evaluate(cfg, factory=scripted_factory)
    assert sorted(k[0] for k in load_records(tmp_path / RECORDS_FILE)) == ["descent", "descent"]
    assert not (tmp_path / "summary.json").exists() and not (tmp_path / ".playing").exists()


def test_unknown_method_or_level_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        evaluate(_config(tmp_path, methods=("descent", "nope")), factory=scripted_factory)
    with pytest.raises(ValueError, match="unknown level 'L9'"):
        evaluate(_config(tmp_path, levels=("L0", "L9")), factory=scripted_factory)
    assert not (tmp_path / RECORDS_FILE).exists()


def test_cli_unknown_level_is_one_line(tmp_path, capsys):
    assert cli.main(["eval", "--levels", "L0", "L9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown level 'L9'" in err[0]


def test_cli_unknown_method_is_one_line(tmp_path, capsys):
    assert cli.main(["eval", "--methods", "pid", "nope", "--levels", "L0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown method 'nope'" in err[0]


def test_cli_arguments():
    cfg = tyro.cli(EvalConfig, args="--methods pid mpc prior --levels L0 L1 L2 L3 L4 --episodes 256 "
                                    "--first-episode 7 --out results/run1 --traces".split())
    assert (cfg.methods, cfg.levels, cfg.episodes, cfg.first_episode, str(cfg.out), cfg.traces) == (
        ("pid", "mpc", "prior"), ("L0", "L1", "L2", "L3", "L4"), 256, 7, "results/run1", True)
    plot = tyro.cli(PlotConfig, args="energy --results results/run1 --out fig_energy.png".split())
    assert (plot.kind, str(plot.results), str(plot.out)) == ("energy", "results/run1", "fig_energy.png")


# ---------------------------------------------------------------------------------------------- reports
def test_summary_json_schema(reference):
    out, summaries = reference
    document = json.loads((out / "summary.json").read_text())
    assert set(document) == {"environment", "summaries", "comparisons"}
    assert document["environment"] == versions.environment()
    rows = document["summaries"]
    assert [(r["method"], r["level"]) for r in rows] == [(m, lv) for m in CFG.methods for lv in CFG.levels]
    keys = {"method", "level", "level_digest", "episodes", "sr_strict", "sr_broad", "sr_strict_ci", "sr_broad_ci",
            "swing_angle_deg", "swing_energy_mj", "time_to_seat_median_s", "time_to_seat_iqr_s"}
    for row, s in zip(rows, summaries):
        assert set(row) == keys and row["episodes"] == 3
        assert row["level_digest"] == level_digest(get_level(row["level"]))
        for rate in ("sr_strict", "sr_broad"):
            lo, hi = row[f"{rate}_ci"]
            assert 0.0 <= lo <= row[rate] <= hi <= 1.0
        assert row["swing_angle_deg"] == pytest.approx(math.degrees(s.swing_angle))
        assert row["swing_energy_mj"] == pytest.approx(1e3 * s.swing_energy)


def test_summary_md_is_a_table(reference):
    out, _ = reference
    md = (out / "summary.md").read_text()
    assert "| Method | Metric | L0 Simplified | L1 Diverse system |" in md
    for row in ("| descent | SR_s / SR_b (%) | 100.0 / 100.0 |", "| hover | SR_s / SR_b (%) | 0.0 / 0.0 |",
                "| θ_s (°) |", "| E (mJ) |", "95 % CI", "| t_seat (s), median [IQR] |",
                "| L0 | descent vs hover | +100.0 |", "McNemar"):
        assert row in md
    assert "3 paired episodes per level (episodes 2–4, seed 0)" in md


def test_traces_match_records(reference):
    out, _ = reference
    records, traces = load_records(out / RECORDS_FILE), load_traces(out / TRACES_FILE)
    assert set(traces) == set(records)
    for key, tr in traces.items():
        assert len(tr.swing_energy) == len(tr.swing_angle) == records[key].steps + 1
        assert sum(tr.swing_energy[1:]) == pytest.approx(records[key].swing_energy_sum, rel=1e-5, abs=1e-12)


def test_plot_energy_writes_png(reference, tmp_path):
    out, _ = reference
    fig = tmp_path / "fig_energy.png"
    assert plot_main(PlotConfig(kind="energy", results=out, out=fig)) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="no traces for method pid"):
        plot_main(PlotConfig(kind="energy", results=out, out=fig, methods=("pid",)))
    with pytest.raises(FileNotFoundError):
        plot_main(PlotConfig(kind="energy", results=tmp_path, out=fig))
