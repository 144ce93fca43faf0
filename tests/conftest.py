import ctypes.util
import os
import sys

import pytest

# Offscreen rendering on a machine without a display uses OSMesa; only ask MuJoCo for it where the library
# exists, so that a machine without it still collects every test (the render tests skip themselves).
HAVE_OSMESA = ctypes.util.find_library("OSMesa") is not None
if HAVE_OSMESA:
    os.environ.setdefault("MUJOCO_GL", "osmesa")
sys.path.insert(0, os.path.dirname(__file__))


@pytest.fixture(autouse=True)
def no_osmesa_request_without_the_library():
    """A test that leaves MUJOCO_GL=osmesa behind where the library is missing breaks `import mujoco` in every
    process spawned later (eval workers): fail that test, not the unrelated ones after it."""
    yield
    if not HAVE_OSMESA and os.environ.get("MUJOCO_GL") == "osmesa":
        del os.environ["MUJOCO_GL"]
        pytest.fail("this test left MUJOCO_GL=osmesa set, but the OSMesa library is not installed")
