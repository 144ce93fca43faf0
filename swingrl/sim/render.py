"""Offscreen OpenGL for rendering without a display (OSMesa on CPUs): the one place that asks MuJoCo for it.

OSMesa is selected only where the library exists: setting ``MUJOCO_GL=osmesa`` without it breaks ``import mujoco``
in every process started afterwards (eval workers inherit the environment). Rendering an *episode of a method*
is an evaluation feature: :mod:`swingrl.eval.render`.
"""

from __future__ import annotations

import ctypes.util
import os


GL_BACKENDS = ("osmesa", "egl", "glfw")  # the values of MUJOCO_GL that mujoco accepts


class MissingLibraryError(FileNotFoundError):
    """A shared library that offscreen rendering needs is not installed."""


def use_offscreen_gl() -> None:
    """Select OSMesa for offscreen rendering unless another MUJOCO_GL backend is chosen (e.g. egl on a GPU)."""
    backend = os.environ.get("MUJOCO_GL", "osmesa")
    if backend not in GL_BACKENDS:
        raise ValueError(f"MUJOCO_GL={backend!r} is not a MuJoCo OpenGL backend; use one of {', '.join(GL_BACKENDS)}")
    if backend != "osmesa":
        return
    if ctypes.util.find_library("OSMesa") is None:
        raise MissingLibraryError("rendering without a display needs the OSMesa library (libOSMesa), which is not "
                                  "installed: `apt-get install libosmesa6`, then run with MUJOCO_GL=osmesa "
                                  "(or MUJOCO_GL=egl where a GPU driver is installed)")
    os.environ["MUJOCO_GL"] = "osmesa"
