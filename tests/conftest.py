import ctypes.util
import os
import sys

# Offscreen rendering on a machine without a display uses OSMesa; only ask MuJoCo for it where the library
# exists, so that a machine without it still collects every test (the render tests skip themselves).
if ctypes.util.find_library("OSMesa") is not None:
    os.environ.setdefault("MUJOCO_GL", "osmesa")
sys.path.insert(0, os.path.dirname(__file__))
