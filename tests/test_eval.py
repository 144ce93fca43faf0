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
from swingrl.episodes import paired_episodes
from swingrl.eval.evaluate import EpisodeError, EvalConfig, evaluate, run_episode
from swingrl.runfiles import LOCK_FILE, RunLocked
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


def test_adopt_copies_the_records_of_the_cells_and_plays_only_the_rest(reference, tmp_path):
    out, summaries = reference
    # every cell of the reference is adopted: nothing is played (an episode played would raise)
    assert evaluate(_config(tmp_path / "all", adopt=(out,)), factory=broken_factory) == summaries
    # one more episode per cell: only those are played, and the adopted lines are the reference's, byte for byte
    more = evaluate(_config(tmp_path / "more", adopt=(out,), episodes=4), factory=scripted_factory)
    lines = (out / RECORDS_FILE).read_text().splitlines()
    assert (tmp_path / "more" / RECORDS_FILE).read_text().splitlines()[:len(lines)] == lines
    assert [s.episodes for s in more] == [4] * len(summaries)
    with pytest.raises(ValueError, match="--adopt: no results directory"):
        evaluate(_config(tmp_path / "none", adopt=(tmp_path / "missing",)), factory=scripted_factory)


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
            "swing_angle_deg", "swing_energy_mj", "time_to_seat_median_s", "time_to_seat_iqr_s", "outcomes"}
    for row, s in zip(rows, summaries):
        assert set(row) == keys and row["episodes"] == 3
        assert sum(row["outcomes"].values()) == 3 and row["outcomes"]["strict"] == round(3 * row["sr_strict"])
        assert row["outcomes"]["strict"] + row["outcomes"]["broad_only"] == round(3 * row["sr_broad"])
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
                "| L0 | descent vs hover | +100.0 |", "McNemar",
                "| Method | Level | strict | broad_only | timeout | resting_on_pin |", "| descent | L0 | 3 | 0 | 0 |"):
        assert row in md
    hover = [line for line in md.splitlines() if line.startswith("| hover | L0 |")]
    assert len(hover) == 1 and hover[0].split("|")[3].strip() == "0"  # the hovering controller never seats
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


def test_energy_figure_legend_says_what_line_and_dots_are(reference):
    out, _ = reference
    fig = energy_figure(load_traces(out / TRACES_FILE).values())
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels[:2] == ["descent", "hover"]
    assert any(label.startswith("line: mean E") for label in labels)
    assert any(label.startswith("dot: an episode's end") for label in labels)


# ---------------------------------------------------------------------------------------------- record fields
def test_records_carry_time_to_seat_and_level_digest(reference):
    out, summaries = reference
    records = load_records(out / RECORDS_FILE)
    for r in records.values():
        assert r.level_digest == level_digest(get_level(r.level))
        assert r.time_to_seat == (pytest.approx(0.1 * r.steps) if r.success_broad else None)
    seated = sorted(r.time_to_seat for r in records.values() if r.method == "descent" and r.level == "L0")
    assert len(seated) == 3 and seated[0] > 0
    s = next(s for s in summaries if (s.method, s.level) == ("descent", "L0"))
    assert s.time_to_seat == pytest.approx(seated[1]) and s.time_to_seat_iqr[0] <= seated[1] <= s.time_to_seat_iqr[1]


def test_variants_keep_their_own_records(tmp_path):
    """A variant and its level in one results directory: two sets of records, named and digested apart."""
    cfg = EvalConfig(methods=("hover",), levels=("L1", "L1:delay=2"), episodes=1, out=tmp_path, workers=1)
    evaluate(cfg, factory=scripted_factory)
    records = load_records(tmp_path / RECORDS_FILE)
    assert sorted(k[1] for k in records) == ["L1", "L1:delay=2"]
    assert {r.level: r.level_digest for r in records.values()} == {
        name: level_digest(get_level(name)) for name in ("L1", "L1:delay=2")}


def test_resume_refuses_records_of_another_level_definition(reference, tmp_path):
    """A record stored under L1 whose digest differs from today's L1 (the ladder changed) is never reused."""
    out, _ = reference
    lines = (out / RECORDS_FILE).read_text().splitlines(keepends=True)
    changed = [json.dumps(dict(json.loads(line), level_digest="ffffffffffff")) + "\n"
               if json.loads(line)["level"] == "L1" else line for line in lines]
    (tmp_path / RECORDS_FILE).write_text("".join(changed))
    with pytest.raises(ValueError, match=r"episodes of L1 with level digest ffffffffffff, but L1 is now defined"):
        evaluate(_config(tmp_path), factory=broken_factory)
    assert (tmp_path / RECORDS_FILE).read_text() == "".join(changed) and not (tmp_path / "summary.json").exists()
    evaluate(_config(tmp_path, levels=("L0",)), factory=broken_factory)  # records of other levels do not matter


# ---------------------------------------------------------------------------------------------- comparisons
def test_comparisons_against_a_reference(reference, tmp_path):
    out, _ = reference
    shutil.copy(out / RECORDS_FILE, tmp_path / RECORDS_FILE)
    evaluate(_config(tmp_path, reference="hover"), factory=broken_factory)
    rows = json.loads((tmp_path / "summary.json").read_text())["comparisons"]
    assert [(r["level"], r["method_a"], r["method_b"]) for r in rows] == [("L0", "descent", "hover"),
                                                                          ("L1", "descent", "hover")]
    l0 = rows[0]
    assert (l0["episodes"], l0["a_only"], l0["b_only"], l0["sr_strict_diff"]) == (3, 3, 0, 1.0)
    assert l0["mcnemar_p"] == pytest.approx(0.25) and l0["sr_strict_diff_ci"][0] > 0.0
    with pytest.raises(ValueError, match="--reference pid is not among the evaluated methods"):
        evaluate(_config(tmp_path, reference="pid"), factory=broken_factory)


# ---------------------------------------------------------------------------------------------- versions
def _summary_with(path, **environment):
    path.write_text(json.dumps({"environment": {**versions.environment(), **environment}, "summaries": []}))


def test_warns_once_when_the_out_dir_was_made_with_other_versions(reference, tmp_path, capsys):
    out, _ = reference
    shutil.copy(out / RECORDS_FILE, tmp_path / RECORDS_FILE)
    _summary_with(tmp_path / "summary.json", mujoco="0.0.1")
    evaluate(_config(tmp_path), factory=broken_factory)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "mujoco 0.0.1 (installed" in warnings[0] and str(tmp_path) in warnings[0]
    evaluate(_config(tmp_path), factory=broken_factory)  # the summary now records the installed versions
    assert "warning" not in capsys.readouterr().err


def test_warns_when_the_shipped_results_were_made_with_other_versions(reference, tmp_path, capsys, monkeypatch):
    out, _ = reference
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(out / RECORDS_FILE, run / RECORDS_FILE)
    shipped = tmp_path / "shipped_summary.json"
    _summary_with(shipped, numpy="1.0.0", cpu="another CPU")  # the CPU model alone does not change the numbers
    monkeypatch.setattr(evaluate_module, "SHIPPED_SUMMARY", shipped)
    evaluate(_config(run), factory=broken_factory)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and str(shipped) in warnings[0] and "numpy 1.0.0" in warnings[0]
    assert "cpu" not in warnings[0]


# ---------------------------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize("flag, value, message", [
    ("--seed", "-1", "--seed must be >= 0, got -1"),
    ("--episodes", "0", "--episodes must be >= 1, got 0"),
    ("--first-episode", "-1", "--first-episode must be >= 0, got -1"),
    ("--workers", "0", "--workers must be >= 1, got 0"),
])
def test_cli_rejects_bad_numbers_up_front(tmp_path, capsys, flag, value, message):
    out = tmp_path / "run"
    assert cli.main(["eval", "--methods", "pid", "--levels", "L0", flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"swingrl eval: error: {message}"]
    assert not out.exists()


def test_cli_help_lists_levels_variants_and_methods(capsys):
    from swingrl.agents.methods import method_names

    with pytest.raises(SystemExit):
        cli.main(["eval", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in method_names()) and "prior-wm" in text
    assert "L0, L1, L2, L3, L4, L5" in text and "LEVEL:FIELD=VALUE" in text and "injected_loss" in text


# ---------------------------------------------------------------------------------------------- the lock
def test_a_second_run_into_the_same_out_is_refused(tmp_path, capsys):
    tmp_path.joinpath(LOCK_FILE).touch()
    with open(tmp_path / LOCK_FILE) as held:  # as a running `swingrl eval` holds it
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(RunLocked, match=f"another `swingrl eval` is writing to {tmp_path}"):
            evaluate(_config(tmp_path), factory=broken_factory)
        assert cli.main(["eval", "--methods", "pid", "--levels", "L0", "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "another `swingrl eval` is writing to" in err[0]
    assert not (tmp_path / RECORDS_FILE).exists()


def test_the_lock_goes_with_a_killed_process(reference, tmp_path):
    out, summaries = reference
    shutil.copy(out / RECORDS_FILE, tmp_path / RECORDS_FILE)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; from swingrl.runfiles import locked\n"
         f"with locked(Path({str(tmp_path)!r})):\n    print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLocked):
            evaluate(_config(tmp_path), factory=broken_factory)
    finally:
        holder.kill()
        holder.wait()
    assert evaluate(_config(tmp_path), factory=broken_factory) == summaries
    assert not (tmp_path / LOCK_FILE).exists()  # a run that ends leaves only its results


def test_sigterm_stops_an_eval_like_ctrl_c_and_keeps_its_records(tmp_path):
    """`kill PID` of a running `swingrl eval`: exit 130, the finished records kept, no traceback and no leaked
    semaphore warning from the worker pool, and the rerun resumes."""
    import signal
    import time

    command = [sys.executable, "-m", "swingrl.cli", "eval", "--methods", "prior", "--levels", "L1", "--episodes", "24",
               "--workers", "2", "--out", str(tmp_path)]
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (tmp_path / RECORDS_FILE).exists() or not (tmp_path / RECORDS_FILE).read_text().strip():
        assert run.poll() is None and time.monotonic() < deadline, run.communicate()
        time.sleep(0.2)
    run.send_signal(signal.SIGTERM)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 130, err
    assert "interrupted; records so far are kept" in err and "Traceback" not in err and "leaked" not in err, err
    kept = (tmp_path / RECORDS_FILE).read_text().splitlines()
    assert 1 <= len(kept) and not (tmp_path / LOCK_FILE).exists()
