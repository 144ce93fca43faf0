"""How the end-effector is driven, behind one small interface.

The task needs three things from whatever carries the cable anchors: accept an executed Cartesian velocity
command, report the end-effector position and velocity, and place it at a start pose. ``SlideGantry`` does
this for the simulation's default end-effector (three slide joints with ``intvelocity`` servos, see
``model.py``). A robot arm — e.g. the iiwa14 of a later issue — implements the same methods, mapping the
Cartesian command to its joints; the task code does not change.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import mujoco
import numpy as np


class EndEffector(Protocol):
    def command(self, ctrl: np.ndarray, velocity: np.ndarray) -> None:
        """Write (n, 3) Cartesian velocity commands (m/s) into the (n, nu) actuator inputs."""

    def position(self, qpos: Sequence[float]) -> tuple[float, float, float]:
        """One simulation's end-effector position (the cable-anchor plate centre) from its joint positions."""

    def velocity(self, qvel: Sequence[float]) -> tuple[float, float, float]:
        """One simulation's end-effector velocity from its joint velocities."""

    def place(self, qpos: np.ndarray, act: np.ndarray, position: np.ndarray) -> None:
        """Put one simulation's end-effector (qpos (nq,), act (na,)) at ``position`` with its servos at rest."""


class SlideGantry:
    """x/y/z slide joints whose qpos is the absolute plate position (slide ``ref`` = nominal pose)."""

    def __init__(self, model: mujoco.MjModel):
        joints = [model.joint(f"ee_{a}") for a in "xyz"]
        actuators = [model.actuator(f"ee_v{a}") for a in "xyz"]
        self.qpos_adr = [int(j.qposadr[0]) for j in joints]
        self.dof_adr = [int(j.dofadr[0]) for j in joints]
        self.ctrl_adr = np.array([int(act.id) for act in actuators])
        self.act_adr = np.array([int(act.actadr[0]) for act in actuators])

    def command(self, ctrl: np.ndarray, velocity: np.ndarray) -> None:
        ctrl[:, self.ctrl_adr] = velocity

    def position(self, qpos: Sequence[float]) -> tuple[float, float, float]:
        x, y, z = self.qpos_adr
        return qpos[x], qpos[y], qpos[z]

    def velocity(self, qvel: Sequence[float]) -> tuple[float, float, float]:
        x, y, z = self.dof_adr
        return qvel[x], qvel[y], qvel[z]

    def place(self, qpos: np.ndarray, act: np.ndarray, position: np.ndarray) -> None:
        qpos[self.qpos_adr] = position
        act[self.act_adr] = position  # intvelocity servo target = current position: no initial jerk
