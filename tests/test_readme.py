"""The README's Python example runs as written (a newcomer copies it first; it once reset the agent mid-episode)."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_the_gymnasium_example_plays_an_episode_to_its_end():
    (block,) = [b for b in _python_blocks() if "gym.make(" in b]
    printed = io.StringIO()
    namespace: dict = {}
    with contextlib.redirect_stdout(printed):
        exec(compile(block, str(README), "exec"), namespace)
    assert namespace["terminated"] or namespace["truncated"]
    strict, steps = printed.getvalue().split()
    assert strict in ("True", "False") and 0 < int(steps) <= 300


def test_every_python_block_of_the_readme_runs():
    blocks = _python_blocks()
    assert blocks  # the front door keeps one short example; the docs pages' blocks run in tests/test_docs.py
    for block in blocks:
        with contextlib.redirect_stdout(io.StringIO()):
            exec(compile(block, str(README), "exec"), {})


# ---------------------------------------------------------------------------------------------- the README's figures
# Every number the README states about results is checked here against the committed files it names, so none goes
# stale when they are regenerated.
ROOT = README.parent
RESULTS = ROOT / "docs" / "results"
METHOD_ROWS = {"PID": "pid", "MPC": "mpc", "Residual-RL": "residual-rl", "SwingRL": "swingrl"}


def _readme() -> str:
    return README.read_text(encoding="utf-8")


def _summaries(folder: str) -> dict[tuple[str, str], dict]:
    data = json.loads((RESULTS / folder / "summary.json").read_text(encoding="utf-8"))
    return {(s["method"], s["level"]): s for s in data["summaries"]}


def test_the_main_jobs_table_is_the_committed_summarys_and_its_episode_count_the_records():
    block = re.search(r"```text\n(.*?)…\n```", _readme(), flags=re.S).group(1)
    summary = (RESULTS / "learned" / "summary.md").read_text(encoding="utf-8")
    for line in block.strip().splitlines():
        assert line in summary.splitlines(), f"README line not in docs/results/learned/summary.md: {line}"
    records = (RESULTS / "learned" / "episodes.jsonl").read_text(encoding="utf-8").splitlines()
    assert f"{len(records):,}".replace(",", " ") + " episodes" in _readme()


def test_the_results_table_is_reproduces_table_ii_beside_the_papers():
    from swingrl.eval.paper_numbers import TABLE_II

    report = (RESULTS / "reproduce" / "REPORT.md").read_text(encoding="utf-8")
    section = report.split("## Table II", 1)[1].split("\n## ", 1)[0]
    ours = {}
    for method in METHOD_ROWS.values():
        row = next(line for line in section.splitlines() if line.startswith(f"| {method} | SR_s / SR_b"))
        cells = [c.strip() for c in row.strip("|").split("|")[2:]]
        ours[method] = [float(c.split(" / ")[0]) for c in cells]
    table = re.search(r"\| method \| L0 \| L1 \| L2 \| L3 \| L4 \|\n\|[-|]+\|\n((?:\|.*\|\n)+)", _readme()).group(1)
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in table.strip().splitlines()]
    assert [r[0] for r in rows] == list(METHOD_ROWS)
    for name, *cells in rows:
        method = METHOD_ROWS[name]
        for level, cell, mine in zip(("L0", "L1", "L2", "L3", "L4"), cells, ours[method]):
            this, paper = (float(x) for x in cell.split(" · "))
            assert this == mine, (name, level, cell)
            assert paper == TABLE_II[(method, level)].sr_strict, (name, level, cell)


def test_the_storm_paragraph_is_the_committed_descent_evaluation():
    s = _summaries("descent")
    comparisons = json.loads((RESULTS / "descent" / "summary.json").read_text())["comparisons"]
    versus = next(c for c in comparisons if c["level"] == "L6" and c["method_a"] == "swingrl"
                  and c["method_b"] == "swingrl-descent")
    storm = " ".join(_readme().split("Beyond the paper, on L6", 1)[1].split("\n\n", 1)[0].split())
    swingrl, prior_wm, descent = (100 * s[(m, "L6")]["sr_strict"] for m in ("swingrl", "prior-wm", "swingrl-descent"))
    expected = [f"SwingRL seats {swingrl:.1f} % strictly", f"prior-wm {prior_wm:.1f} %", f"seats {descent:.1f} %",
                f"+{-100 * versus['sr_strict_diff']:.1f} points", f"p = {versus['mcnemar_p']:.1e}",
                f"{descent / prior_wm:.1f}× prior-wm", f"L4 {100 * s[('swingrl-descent', 'L4')]['sr_strict']:.1f} %",
                f"seated in {s[('swingrl-descent', 'L4')]['time_to_seat_median_s']:.1f} s instead of "
                f"{s[('swingrl', 'L4')]['time_to_seat_median_s']:.1f} s"]
    missing = [text for text in expected if text not in storm]
    assert not missing, f"the README's L6 paragraph lacks {missing}: {storm}"
    assert all(s[("swingrl-descent", level)]["sr_strict"] >= s[("swingrl", level)]["sr_strict"] - 0.01
               for level in ("L0", "L1", "L2", "L3", "L4", "L5"))  # "keeps L0–L5"
