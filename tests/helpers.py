"""Small shared pieces for the simulator tests."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from swingrl.rollout import play
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.env import HoistEnv
from swingrl.sim.scenario import StartPose
from swingrl.sim.wind import WindParams

AT_REST = StartPose(ee_offset=(0.0, 0.0), swing_tilt=0.0, swing_velocity=(0.0, 0.0), tilt_direction=0.0)


def calm(level: str, episode: int = 0, start: StartPose = AT_REST, wind: WindParams | None = None, **physical):
    """A level's scenario with a chosen start and wind (default: at rest, no wind)."""
    scen = scenario_lib.sample(level, episode)
    phys = dataclasses.replace(scen.physical, **physical) if physical else scen.physical
    return scenario_lib.override(scen, physical=phys, start=start, wind=wind or WindParams())


class Scripted:
    """A privileged scripted policy(state, info) → action as a rollout policy (it reads the true state)."""

    def __init__(self, policy):
        self.policy, self.info = policy, None

    def reset(self, obs) -> None:
        self.info = None

    def observe_privileged(self, info: dict) -> None:
        self.info = info

    def act(self, obs) -> np.ndarray:
        return self.policy(self.info["state"], self.info)


def run(env: HoistEnv, scenario, policy, max_steps: int = 300):
    """Reset to ``scenario`` and roll a policy(state, info) → action; returns (list of post-step infos, final info)."""
    log = play(env, Scripted(policy), scenario=scenario, max_steps=max_steps)
    return log.infos[1:], log.infos[-1]


def descend(vz: float = -0.05):
    """Straight-down scripted descent with zero horizontal command."""
    return lambda state, info: np.array([0.0, 0.0, vz])


def assert_independent_of_numpy_simd_dispatch(script: str) -> None:
    """Run ``script`` (it prints a digest) with NumPy's CPU-dispatched kernels on and all switched off: the digests
    must match, so a result does not depend on which SIMD kernels this machine's NumPy picks."""
    from numpy._core import _multiarray_umath as umath

    dispatched = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
    if not dispatched:
        pytest.skip("this CPU runs NumPy's baseline kernels only: nothing to switch off")

    def digest(disabled: str) -> str:
        env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=disabled)
        return subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                              check=True).stdout.strip()

    assert digest("") == digest(" ".join(dispatched))
