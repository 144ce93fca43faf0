"""Command-line option types: a setting that may be left unset, its help saying what leaving it out does.

A config field ``int | None = None`` shows in ``--help`` as ``{None}|INT`` with "(default: None)" after the
help's own default; these aliases (for tyro, which builds every ``swingrl`` command from its config dataclass)
show the value's type and leave the default to the help text. ``None`` is still accepted on the command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import tyro


def unset(metavar: str, default: str = ""):
    """tyro's argument settings for an optional value: its ``metavar``, and ``default`` in place of its repr."""
    return tyro.conf.arg(metavar=metavar, help_behavior_hint=f"(default: {default})" if default else "")


def shown_default(text: str):
    """tyro's argument settings for a default whose repr would mislead in ``--help`` (an absolute path of this
    install): ``text`` in its place."""
    return tyro.conf.arg(help_behavior_hint=f"(default: {text})")


MaybeInt = Annotated[int | None, unset("INT")]
MaybeFloat = Annotated[float | None, unset("FLOAT")]
MaybeStr = Annotated[str | None, unset("STR")]
MaybePath = Annotated[Path | None, unset("PATH")]
MaybeInts = Annotated[tuple[int, ...] | None, unset("INT [INT ...]")]
