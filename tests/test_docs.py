"""The documentation works as written: every ```python block of the README and of the docs pages runs, the MkDocs
site builds with ``--strict`` (no broken link, anchor or docstring), and no page narrates its own history (that is
CHANGELOG.md's job)."""

from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
RESULTS = DOCS / "results"  # committed outputs of the commands, not hand-written pages
PAGES = [README] + sorted(p for p in DOCS.rglob("*.md") if RESULTS not in p.parents)

BLOCK = re.compile(r"^```python\n(.*?)^```", flags=re.S | re.M)


def _blocks() -> list[tuple[Path, int, str]]:
    found = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for match in BLOCK.finditer(text):
            line = text.count("\n", 0, match.start(1)) + 1
            found.append((page, line, match.group(1)))
    return found


BLOCKS = _blocks()


def test_the_pages_hold_python_blocks():
    assert any(page == README for page, _, _ in BLOCKS)
    assert any(page != README for page, _, _ in BLOCKS)


@pytest.mark.parametrize("page,line,block", BLOCKS,
                         ids=[f"{p.relative_to(ROOT)}:{line}" for p, line, _ in BLOCKS])
def test_every_python_block_runs(page: Path, line: int, block: str, monkeypatch):
    from swingrl.agents import methods

    monkeypatch.chdir(ROOT)  # paths in the examples (checkpoints/…) are relative to the repository root
    for registry in ("METHODS", "CONTROLLERS"):  # a page that registers a method (new_method.md) leaves no trace
        monkeypatch.setattr(methods, registry, dict(getattr(methods, registry)))
    # Line numbers in a traceback are the page's own: pad the block to where it starts.
    code = compile("\n" * (line - 1) + block, str(page), "exec")
    with contextlib.redirect_stdout(io.StringIO()):
        exec(code, {"__name__": "__docs__"})


HISTORY = re.compile(r"\b(earlier|previously|this session|previous session|we changed|no longer)\b", re.I)
# Work items and their history live in the tracker and CHANGELOG.md, not in code, tests, benchmarks or pages.
TRACKER = re.compile(r"\b(the|this|that|an|its) issue(s|'s)?\b|\bissue ?#\d+|\b(this|previous|last) session\b", re.I)
SOURCES = [p for folder in ("swingrl", "tests", "benchmarks", "scripts") for p in sorted((ROOT / folder).rglob("*"))
           if p.suffix in (".py", ".sh") and p != Path(__file__).resolve()] + PAGES  # this file spells the patterns


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_no_page_narrates_its_history(page: Path):
    hits = [f"{page.relative_to(ROOT)}:{i}: {line.strip()}"
            for i, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1) if HISTORY.search(line)]
    assert not hits, "history belongs in CHANGELOG.md:\n" + "\n".join(hits)


def test_no_code_test_benchmark_or_page_speaks_of_the_tracker_or_of_sessions():
    hits = [f"{path.relative_to(ROOT)}:{i}: {line.strip()}" for path in SOURCES
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if TRACKER.search(line)]
    assert not hits, "work items and history belong in the tracker and CHANGELOG.md:\n" + "\n".join(hits)
    tracker_talk = ("as the " + "issue asks", "see " + "issue #" + "12")  # spelt in pieces: this file is not scanned
    assert all(TRACKER.search(t) for t in tracker_talk) and not TRACKER.search("a Zenoh session")


def test_the_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (the docs extra: pip install -e '.[docs]')")
    pytest.importorskip("material", reason="mkdocs-material is not installed (the docs extra)")
    pytest.importorskip("mkdocstrings_handlers.python", reason="mkdocstrings[python] is not installed (the docs extra)")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                            cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "api" / "index.html").is_file()
    assert (tmp_path / "site" / "results" / "learned" / "episodes.jsonl").is_file()  # linked from the pages
