"""`swingrl reproduce` end to end on a shrunken experiment table: the report, resume, missing checkpoints,
--render-only; and the paper's numbers as transcribed."""

from __future__ import annotations

import contextlib
import dataclasses
import json

import pytest
import tyro

from swingrl.agents.methods import METHODS
from swingrl.eval import paper_numbers as paper
from swingrl.eval import experiments as ex
from swingrl.eval import reproduce as rep
from swingrl.eval import reproduce_report as report_md
from swingrl.eval.backends import EpisodePlayer
from swingrl.eval.evaluate import EvalConfig, evaluate
from swingrl.eval.metrics import RECORDS_FILE, load_records
from swingrl.levels import get_level

# The real experiments with fewer methods and levels; 2 episodes per cell (a few dozen episodes in all).
SMALL = (
    dataclasses.replace(rep.EXPERIMENTS[0], methods=("pid", "prior", "swingrl"), levels=("L0", "L3")),
    dataclasses.replace(rep.EXPERIMENTS[1], levels=("L3",)),
    dataclasses.replace(rep.EXPERIMENTS[2], levels=("L4:delay=1,loss=0.5",)),
    dataclasses.replace(rep.EXPERIMENTS[3], levels=("L4:wind=6-8", "L4:wind=8-10")),
    dataclasses.replace(rep.EXPERIMENTS[4], levels=("L5:injected_loss=0.3",)),
)
FOLDERS = [e.name for e in SMALL]


def _config(out, tmp_path, **changes) -> rep.ReproduceConfig:
    base = rep.ReproduceConfig(out=out, episodes=2, workers=1, figures=False, seeds_dir=tmp_path / "no-seeds",
                               checkpoints={"swingrl-no-curriculum": tmp_path / "no-such-checkpoint"})
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reproduce")
    cfg = _config(tmp / "results", tmp)
    report = rep.reproduce(cfg, SMALL).read_text(encoding="utf-8")
    records = {name: (cfg.out / name / RECORDS_FILE).read_bytes() for name in FOLDERS}
    return cfg, report, records


def test_report_has_every_table_with_the_papers_numbers_beside_ours(run):
    cfg, report, _ = run
    for heading in ("## Table II", "## Table III (a)", "## Table III (b)", "## Table III (c)", "## Table IV",
                    "## Seeds", "## Fig. 3", "## Fig. 4", "## Runs, wall time and versions"):
        assert heading in report
    pid_row = next(line for line in report.splitlines() if line.startswith("| pid | SR_s / SR_b (%) · paper"))
    assert "· 70.7 / 100.0" in pid_row and "· 0.0 / 0.8" in pid_row  # the paper's L0 and L3 beside ours
    assert "| d = 100 ms, p = 0.5 | w/o WM |" in report and "| 10.9 |" in report  # Table III (b), paper's SR_s
    assert "8–10 m/s (**beyond the paper**)" in report and "| 6–8 m/s | ours |" in report
    assert "85 (17/20)" in report and "70 (14/20)" in report  # Table IV: the rig's trials
    assert (cfg.out / ex.FIG3_FILE).exists()


def test_success_rates_carry_intervals_and_paired_tests(run):
    cfg, report, _ = run
    records = load_records(cfg.out / "table3b" / RECORDS_FILE)
    ours = [r for r in records.values() if r.method == "swingrl"]
    strict = sum(r.success_strict for r in ours)
    row = next(line for line in report.splitlines() if line.startswith("| d = 100 ms, p = 0.5 | ours |"))
    assert f"| {100 * strict / 2:.1f} [" in row  # SR_s with its Wilson interval, from the records
    other = next(line for line in report.splitlines() if line.startswith("| d = 100 ms, p = 0.5 | w/o WM |"))
    assert "p = " in other  # McNemar against ours
    assert "| L3 | pid | " in report and "McNemar" in report  # Table II's paired comparisons with swingrl


def test_a_missing_checkpoint_is_a_row_saying_so(run):
    _, report, _ = run
    row = next(line for line in report.splitlines() if "| w/o curriculum |" in line)
    assert "not available (no shipped checkpoint: train with `swingrl train --method swingrl --no-curriculum" in row
    assert "| 89.1 |" in row  # the paper's number is still there


def test_records_are_adopted_across_experiments_not_replayed(run):
    cfg, _, _ = run
    table2 = (cfg.out / "table2" / RECORDS_FILE).read_text().splitlines()
    table3a = (cfg.out / "table3a" / RECORDS_FILE).read_text().splitlines()
    swingrl_l3 = [line for line in table2 if '"method": "swingrl", "level": "L3"' in line]
    assert len(swingrl_l3) == 2 and set(swingrl_l3) <= set(table3a)  # the same lines, byte for byte
    timing = json.loads((cfg.out / "table3a" / rep.TIMING_FILE).read_text())
    assert timing["sessions"][0]["episodes_played"] == 2  # only swingrl-no-residual on L3 was played


def test_seeds_section_names_the_missing_seeds_and_the_command(run):
    _, report, _ = run
    assert "swingrl seed 1 (no artifact at" in report and "swingrl sweep --train.method swingrl --seeds 1 2" in report


def test_seeds_found_are_evaluated_on_l4_and_averaged(tmp_path):
    """Two extra 'seeds' that are copies of the shipped policy: each gets its own L4 records, identical to each
    other, so the mean is that value and the std zero; the missing Residual-RL seeds keep their command."""
    import shutil

    seeds = tmp_path / "seeds"
    for seed in (1, 2):
        shutil.copytree(METHODS["swingrl"].default_checkpoint, seeds / f"swingrl_s{seed}")
    cfg = _config(tmp_path / "results", tmp_path, seeds_dir=seeds, experiments=("seeds",))
    report = rep.reproduce(cfg, SMALL).read_text(encoding="utf-8")
    one, two = (load_records(cfg.out / "seeds" / f"swingrl_s{s}" / RECORDS_FILE) for s in (1, 2))
    assert len(one) == 2 and list(one.values()) == list(two.values())
    strict = 100 * sum(r.success_strict for r in one.values()) / 2
    section = report.split("## Seeds")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith(("| swingrl | ", "| **swingrl** | "))]
    assert [row.split(" | ")[1] for row in rows] == ["1", "2", "**mean ± std (2 seeds)**"]
    assert rows[0].split(" | ")[2] == f"{strict:.1f}" and rows[2].split(" | ")[2] == f"{strict:.1f} ± 0.0"
    assert "residual-rl seed 1 (no artifact at" in report and "--train.method residual-rl --seeds 1 2" in report


def test_rerun_resumes_and_render_only_rewrites_the_same_report(run, tmp_path):
    cfg, _, records = run
    out = tmp_path / "results"
    import shutil

    shutil.copytree(cfg.out, out)
    rerun = dataclasses.replace(cfg, out=out)
    # An interrupted run: the last record of Table III (b) never made it to disk.
    lines = (out / "table3b" / RECORDS_FILE).read_text().splitlines(keepends=True)
    (out / "table3b" / RECORDS_FILE).write_text("".join(lines[:-1]))
    report = rep.reproduce(rerun, SMALL).read_text(encoding="utf-8")
    for name in FOLDERS:
        timing = json.loads((out / name / rep.TIMING_FILE).read_text())
        assert timing["sessions"][-1]["episodes_played"] == (1 if name == "table3b" else 0)
        if name != "table3b":
            assert (out / name / RECORDS_FILE).read_bytes() == records[name]  # untouched
    assert load_records(out / "table3b" / RECORDS_FILE) == load_records(cfg.out / "table3b" / RECORDS_FILE)
    assert "over 2 run(s)" in report

    before = {name: (out / name / RECORDS_FILE).read_bytes() for name in FOLDERS}
    run_file = (out / rep.RUN_FILE).read_text()
    (out / rep.REPORT_FILE).unlink()
    again = rep.reproduce(dataclasses.replace(rerun, render_only=True), SMALL).read_text(encoding="utf-8")
    assert again == report
    assert {name: (out / name / RECORDS_FILE).read_bytes() for name in FOLDERS} == before
    assert (out / rep.RUN_FILE).read_text() == run_file  # render-only is not a session


def test_render_only_reports_unrun_cells_and_unrendered_figures(tmp_path):
    out = tmp_path / "results"
    (out / ex.FIG4_DIR).mkdir(parents=True)
    (out / ex.FIG4_DIR / "status.json").write_text(json.dumps({"rendered": False, "reason": "no OSMesa"}))
    report = rep.reproduce(_config(out, tmp_path, render_only=True), SMALL).read_text(encoding="utf-8")
    assert "| pid | SR_s / SR_b (%) · paper | not run · 70.7 / 100.0 |" in report
    assert "Not rendered: no OSMesa. The rest of the report is complete." in report
    assert not (out / "table2").exists()
    with pytest.raises(FileNotFoundError, match="holds no results"):
        rep.reproduce(_config(tmp_path / "nothing", tmp_path, render_only=True), SMALL)


def test_episode_counts_and_selection():
    full, quick = rep.ReproduceConfig(), rep.ReproduceConfig(quick=True)
    counts = {e.name: rep.episodes_per_cell(full, e) for e in rep.EXPERIMENTS}
    assert counts == {"table2": 256, "table3a": 256, "table3b": 256, "table3c": 128, "table4": 256, "storm": 256,
                      "descent": 256}
    assert {rep.episodes_per_cell(quick, e) for e in rep.EXPERIMENTS} == {16}
    cfg = tyro.cli(rep.ReproduceConfig, args=["--quick", "--experiments", "table2", "fig4", "--backend", "ray"])
    assert cfg.quick and cfg.experiments == ("table2", "fig4") and cfg.backend == "ray"
    with pytest.raises(ValueError, match="unknown table9"):
        ex.selected_steps(dataclasses.replace(cfg, experiments=("table9",)), rep.EXPERIMENTS)


def test_table_iii_b_pins_100_and_200_ms_and_the_loss_rates():
    levels = [get_level(lv) for lv in rep.EXPERIMENTS[2].levels]
    assert sorted((lv.channel.delays, lv.channel.loss_rate) for lv in levels) == [
        ((1,), (0.3, 0.3)), ((1,), (0.5, 0.5)), ((2,), (0.3, 0.3)), ((2,), (0.5, 0.5))]
    assert [get_level(lv).wind_speed for lv in rep.EXPERIMENTS[3].levels] == [
        (0.0, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 8.0), (8.0, 10.0)]


def test_paper_numbers_use_our_names_and_agree_across_tables():
    for table in (paper.TABLE_II, paper.TABLE_IIIA, paper.TABLE_IIIB, paper.TABLE_IIIC, paper.TABLE_IV):
        for method, level in table:
            assert method in METHODS and get_level(level).name == level
    for level in ("L1", "L2", "L3", "L4"):  # Table III (a)'s "ours" rows repeat Table II's SwingRL rows
        a, b = paper.TABLE_IIIA[("swingrl", level)], paper.TABLE_II[("swingrl", level)]
        assert (a.sr_strict, a.sr_broad, a.swing_angle_deg) == (b.sr_strict, b.sr_broad, b.swing_angle_deg)
    assert {lv for _, lv in paper.TABLE_IIIC} | ex.BEYOND_PAPER == set(rep.EXPERIMENTS[3].levels)
    assert sum(c.successes[0] for c in paper.TABLE_IV.values()) == 18 + 16 + 17 + 14 + 15 + 12


class _InProcess:
    """Episodes played in this process (two short episodes do not pay for a worker's imports)."""

    @contextlib.contextmanager
    def episodes(self, tasks, factory, out):
        player = EpisodePlayer()
        yield (player.run(factory, task) for task in tasks)


def test_the_storm_section_is_rendered_from_its_records_and_marked_beyond_the_paper(tmp_path):
    storm = dataclasses.replace(_experiment("storm"), methods=("pid", "prior"), levels=("L6",), reference="prior")
    cfg = _config(tmp_path / "results", tmp_path, episodes=1)
    evaluate(EvalConfig(methods=storm.methods, levels=storm.levels, episodes=1, out=cfg.out / "storm"),
             backend=_InProcess())
    report = rep.render_report(cfg, (storm,), draw_figures=False)
    section = report[report.index("## Beyond the paper: L6 Storm"):report.index("## Seeds")]
    assert "**Not in the paper**" in section and "6–10 m/s" in section and "0.1–0.25" in section
    records = load_records(cfg.out / "storm" / RECORDS_FILE)
    for method in ("pid", "prior"):
        (record,) = [r for r in records.values() if r.method == method and r.level == "L6"]
        title = f"| L6 Storm (beyond the paper) | {method} |"
        row = next(line for line in section.splitlines() if line.startswith(title))
        assert row.split(" | ")[2].startswith(f"{100.0 * record.success_strict:.1f} [")  # SR_s as its record gives it
        counts = next(line for line in section.splitlines() if line.startswith(f"| {method} | L6 |"))
        assert sum(int(c) for c in counts.strip("| ").split(" | ")[2:]) == 1  # every episode's ending is counted
    assert "| L6 | pid |" in section  # the paired comparison with the reference


def _experiment(name: str) -> rep.Experiment:
    return next(e for e in rep.EXPERIMENTS if e.name == name)


def test_the_descent_section_counts_pin_contact_endings_in_pairs(tmp_path):
    descent = dataclasses.replace(_experiment("descent"), methods=("pid", "prior"), levels=("L6",), reference="prior")
    cfg = _config(tmp_path / "results", tmp_path, episodes=3)
    evaluate(EvalConfig(methods=descent.methods, levels=descent.levels, episodes=3, out=cfg.out / "descent"),
             backend=_InProcess())
    report = rep.render_report(cfg, (descent,), draw_figures=False)
    section = report[report.index("## Beyond the paper: swingrl-descent"):report.index("## Seeds")]
    assert "**Not in the paper.**" in section and "| L6 Storm (beyond the paper) | pid |" in section
    records = load_records(cfg.out / "descent" / RECORDS_FILE)
    resting = {m: sum(r.failure == "resting_on_pin" for r in records.values() if r.method == m) for m in ("pid", "prior")}
    table = section[section.index("| Level | other | broad_only |"):]
    row = next(line for line in table.splitlines() if line.startswith("| L6 | pid |"))
    assert row.split(" | ")[3].startswith(f"{resting['prior']} / {resting['pid']} (")
    prior, pid = ([r for r in records.values() if r.method == m] for m in ("prior", "pid"))
    assert report_md._paired_counts(prior, pid, lambda r: True) == "3 / 3 (0 / 0, p = 1)"
    assert report_md._paired_counts(prior, pid, lambda r: r.method == "prior") == "3 / 0 (3 / 0, p = 0.25)"
