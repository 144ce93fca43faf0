"""How the end-effector is driven, behind one small interface.

The task needs four things from whatever carries the cable anchors: accept an executed Cartesian velocity
command, report the end-effector position and velocity, say where its nominal (home) pose is, and place it at a
start pose. ``SlideGantry`` does this for the simulation's default end-effector (three slide joints with
``intvelocity`` servos, see ``model.py``); :class:`swingrl.sim.iiwa14.Iiwa14Arm` does it for the KUKA LBR iiwa 14,
mapping the Cartesian command to its seven joints by differential IK. The task code does not change.
:func:`make_end_effector` picks one by ``EnvConfig.end_effector``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import mujoco
import numpy as np

from swingrl.sim.config import EnvConfig

Vector3 = tuple[float, float, float]


class EndEffector(Protocol):
    def home(self, model: mujoco.MjModel) -> np.ndarray:
        """(3,) the plate centre in ``model``'s nominal ("home" keyframe) pose: it depends on the cable length, so
        every episode's model has its own."""

    def bind(self, batch) -> None:
        """Called once the ``mujoco.batch.Batch`` of the N simulations exists (per-simulation state, live views)."""

    def command(self, ctrl: np.ndarray, velocity: np.ndarray, ids: np.ndarray) -> None:
        """Write (n, 3) Cartesian velocity commands (m/s) of simulations ``ids`` into their (n, nu) actuator inputs."""

    def kinematics(self, qpos: Sequence[float], qvel: Sequence[float]) -> tuple[Vector3, Vector3]:
        """One simulation's end-effector position (the cable-anchor plate centre) and velocity from its joint state."""

    def place(self, i: int, qpos: np.ndarray, act: np.ndarray, position: np.ndarray) -> None:
        """Put simulation i's end-effector (qpos (nq,), act (na,)) at ``position`` with its servos at rest."""


class SlideGantry:
    """x/y/z slide joints whose qpos is the absolute plate position (slide ``ref`` = nominal pose)."""

    def __init__(self, model: mujoco.MjModel):
        joints = [model.joint(f"ee_{a}") for a in "xyz"]
        actuators = [model.actuator(f"ee_v{a}") for a in "xyz"]
        self.qpos_adr = [int(j.qposadr[0]) for j in joints]
        self.dof_adr = [int(j.dofadr[0]) for j in joints]
        self.ctrl_adr = np.array([int(act.id) for act in actuators])
        self.act_adr = np.array([int(act.actadr[0]) for act in actuators])

    def home(self, model: mujoco.MjModel) -> np.ndarray:
        return model.body("end_effector").pos

    def bind(self, batch) -> None:
        pass

    def command(self, ctrl: np.ndarray, velocity: np.ndarray, ids: np.ndarray) -> None:
        ctrl[:, self.ctrl_adr] = velocity

    def kinematics(self, qpos: Sequence[float], qvel: Sequence[float]) -> tuple[Vector3, Vector3]:
        x, y, z = self.qpos_adr
        dx, dy, dz = self.dof_adr
        return (qpos[x], qpos[y], qpos[z]), (qvel[dx], qvel[dy], qvel[dz])

    def place(self, i: int, qpos: np.ndarray, act: np.ndarray, position: np.ndarray) -> None:
        qpos[self.qpos_adr] = position
        act[self.act_adr] = position  # intvelocity servo target = current position: no initial jerk


def make_end_effector(model: mujoco.MjModel, config: EnvConfig) -> EndEffector:
    """The interface to the end-effector that ``model`` was built with (``config.end_effector``)."""
    if config.end_effector == "gantry":
        return SlideGantry(model)
    from swingrl.sim.iiwa14 import Iiwa14Arm

    return Iiwa14Arm(model, config.control_dt)
