"""The README's Python example runs as written (a newcomer copies it first; it once reset the agent mid-episode)."""

from __future__ import annotations

import contextlib
import io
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
