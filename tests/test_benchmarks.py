"""The benchmarks still run: each script end to end in its smallest configuration (numbers are not checked here;
machines are noisy, and speed is what the scripts report, never what a test asserts).

A benchmark is only run by hand, so nothing else notices when a change elsewhere breaks one: train_speed.py called
a trainer method with a flag that had been removed, and failed for days before anyone ran it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import HAVE_OSMESA

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

# script: (smallest arguments, a line its report must print)
SMALL = {
    "sim_speed.py": (["--steps", "20", "--repeats", "1", "--vector-envs", "2"], "vector env"),
    "arm_speed.py": (["--steps", "20", "--chunk", "10", "--level", "L1"], "arm"),
    "wm_latency.py": (["--steps", "40", "--repeats", "1"], "age"),
    "eval_speed.py": (["--methods", "prior", "--level", "L0", "--episodes", "1", "--workers", "1"], "prior"),
    "train_speed.py": (["--quick", "--repeats", "1", "--num-steps", "16", "--latency-steps", "30",
                        "--probe-steps", "20"], "Projection"),
    "rig_latency.py": (["--quick"], "latency"),
    "install_size.py": (["--quick"], "first command"),
    "camera_channel.py": (["--episodes", "1", "--out", "camera_channel.txt"], "frames lost"),
    "perceive_latency.py": (["--sets", "3", "--out", "perceive_latency.txt"], "frame set"),
}
RENDERS = {"perceive_latency.py"}  # need offscreen GL (OSMesa)


def test_every_benchmark_has_a_smoke_run():
    scripts = {p.name for p in BENCHMARKS.glob("*.py")}
    # reproduce_time.py projects from a `swingrl reproduce --quick` results folder; tests/test_reproduce.py covers
    # the run that writes one, and the script itself only reads records
    assert scripts - {"reproduce_time.py"} == set(SMALL)


@pytest.mark.parametrize("script", sorted(SMALL))
def test_benchmark_runs_in_its_smallest_configuration(script, tmp_path):
    if script in RENDERS and not HAVE_OSMESA:
        pytest.skip("rendering needs the OSMesa library (libosmesa6)")
    args, expected = SMALL[script]
    env = {**os.environ, "PYTHONPATH": str(BENCHMARKS.parent)}
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path, env=env)
    assert done.returncode == 0, f"{script} failed:\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    assert expected.lower() in done.stdout.lower(), done.stdout[-2000:]
