"""The versions every result depends on, recorded beside it (summaries, artifact metadata).

Chaotic swing amplifies any last-bit change, so the records of an episode are reproducible only with the same
versions of the libraries that compute it; ``requirements/pinned.txt`` pins them, and this module records them.
"""

from __future__ import annotations

import platform
import sys
from importlib import metadata

NUMERIC_PACKAGES = ("mujoco", "numpy", "scipy", "osqp", "torch")  # the packages that change the numbers


def package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo), else what the platform module knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> dict[str, str | None]:
    """Python, the numeric packages and the CPU model, as a flat JSON-ready dict."""
    return {"python": platform.python_version(), **{p: package_version(p) for p in NUMERIC_PACKAGES},
            "cpu": cpu_model(), "platform": sys.platform}


def numeric_differences(recorded: dict, current: dict | None = None) -> dict[str, tuple]:
    """{package: (recorded, installed)} for the numeric packages (and Python) whose versions differ."""
    current = current or environment()
    return {k: (recorded.get(k), current.get(k)) for k in ("python", *NUMERIC_PACKAGES)
            if k in recorded and recorded.get(k) != current.get(k)}
