"""Offscreen OpenGL for rendering without a display (OSMesa on CPUs): the one place that asks MuJoCo for it.

OSMesa is selected only where the library exists: setting ``MUJOCO_GL=osmesa`` without it breaks ``import mujoco``
in every process started afterwards (eval workers inherit the environment). Rendering an *episode of a method*
is an evaluation feature: :mod:`swingrl.eval.render`.
"""

from __future__ import annotations

import ctypes.util
import os


class MissingLibraryError(FileNotFoundError):
    """A shared library that offscreen rendering needs is not installed."""


def use_offscreen_gl() -> None:
    """Select OSMesa for offscreen rendering unless another MUJOCO_GL backend is chosen (e.g. egl on a GPU)."""
    if os.environ.get("MUJOCO_GL", "osmesa") != "osmesa":
        return
    if ctypes.util.find_library("OSMesa") is None:
        raise MissingLibraryError("rendering without a display needs the OSMesa library (libOSMesa), which is not "
                                  "installed: `apt-get install libosmesa6`, then run with MUJOCO_GL=osmesa "
                                  "(or MUJOCO_GL=egl where a GPU driver is installed)")
    os.environ["MUJOCO_GL"] = "osmesa"
