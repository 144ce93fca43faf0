"""Small shared pieces for the simulator tests."""

from __future__ import annotations

import numpy as np

from swingrl.sim import scenario as scenario_lib
from swingrl.sim.env import HoistEnv
from swingrl.sim.scenario import StartPose
from swingrl.sim.wind import WindParams

AT_REST = StartPose(ee_offset=(0.0, 0.0), swing_tilt=0.0, swing_velocity=(0.0, 0.0), tilt_direction=0.0)


def calm(level: str, episode: int = 0, start: StartPose = AT_REST, wind: WindParams | None = None, **physical):
    """A level's scenario with a chosen start and wind (default: at rest, no wind)."""
    import dataclasses

    scen = scenario_lib.sample(level, episode)
    phys = dataclasses.replace(scen.physical, **physical) if physical else scen.physical
    return scenario_lib.override(scen, physical=phys, start=start, wind=wind or WindParams())


def run(env: HoistEnv, scenario, policy, max_steps: int = 300):
    """Reset to ``scenario`` and roll a policy(state, info) → action; returns (list of infos, final info)."""
    infos = []
    _, info = env.reset(options={"scenario": scenario})
    for _ in range(max_steps):
        _, _, term, trunc, info = env.step(policy(info["state"], info))
        infos.append(info)
        if term or trunc:
            break
    return infos, info


def descend(vz: float = -0.05):
    """Straight-down scripted descent with zero horizontal command."""
    return lambda state, info: np.array([0.0, 0.0, vz])
