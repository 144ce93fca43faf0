"""Every command's ``--help`` reads as text for a user: no parser artefacts, no markup, no path of this install."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

from swingrl import cli

ROOT = str(Path(cli.__file__).resolve().parents[1])
ARTEFACTS = {
    "{None}": "an optional value shown as {None}|TYPE (swingrl.options: MaybeInt, MaybePath, …)",
    "(default: None)": "a default of None repeated after the help's own (swingrl.options)",
    "(default: )": "an empty default shown as nothing (swingrl.options.shown_default)",
    "``": "reST double backticks (help texts are Markdown: single backticks)",
    ":func:": "a Sphinx role", ":class:": "a Sphinx role", ":mod:": "a Sphinx role", ":meth:": "a Sphinx role",
    ROOT: "an absolute path of this install as a default (swingrl.options.shown_default)",
}


def help_text(command: str, monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "400")  # one line per option: an artefact is never split across a wrap
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        cli.main([*command.split(), "--help"])
    assert exit_.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize("command", list(cli._COMMANDS))
def test_help_has_no_parser_artefacts_markup_or_install_paths(command, monkeypatch):
    text = help_text(command, monkeypatch)
    assert "usage: swingrl" in text
    found = [f"{pattern!r} ({why}): {next(line.strip() for line in text.splitlines() if pattern in line)[:160]}"
             for pattern, why in ARTEFACTS.items() if pattern in text]
    assert not found, f"swingrl {command} --help:\n" + "\n".join(found)


def test_an_unset_option_still_accepts_none_and_a_value():
    from swingrl.eval.evaluate import EvalConfig
    import tyro

    assert tyro.cli(EvalConfig, args=["--workers", "3"]).workers == 3
    assert tyro.cli(EvalConfig, args=["--workers", "None"]).workers is None
    assert tyro.cli(EvalConfig, args=[]).workers is None
