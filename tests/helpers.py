"""Small shared pieces for the simulator tests."""

from __future__ import annotations

import dataclasses

import numpy as np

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
