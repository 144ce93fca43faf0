"""The rig's fixed geometry, masses and gravity, and the per-episode physical parameters: plain data.

A leaf of ``sim``: the MuJoCo model builder (:mod:`swingrl.sim.model`), the iiwa14 arm, the scenario and the
controllers (the prior's pin layout, the MPC's pendulum) all read these numbers from here, so none of them
needs the builder to know the rig.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swingrl.levels import NOMINAL_CABLE_LENGTH, NOMINAL_PAYLOAD_MASS

GRAVITY = 9.81  # m/s^2
AIR_DENSITY = 1.204  # kg/m^3, 20 °C


@dataclass(frozen=True)
class Geometry:
    """Fixed rig geometry (SI). Pin height and socket depth are our choice; the paper does not state them."""

    payload_size: tuple[float, float, float] = (0.200, 0.200, 0.355)  # x, y, z extents
    pin_radius: float = 0.005  # φ10 mm rebar
    pin_height: float = 0.050  # pins stand 50 mm proud of the floor
    socket_depth: float = 0.060  # sockets are 60 mm deep, so a seated payload rests on the floor, not the pins
    pin_spacing: float = 0.120  # pins (and sockets) sit at (±60 mm, ±60 mm)
    anchor_inset: float = 0.010  # cable anchors sit 10 mm in from the payload's top corners
    ee_size: tuple[float, float, float] = (0.240, 0.240, 0.020)  # end-effector plate
    cable_radius: float = 0.002  # visual / inertia only; cables do not collide
    start_height: float = 0.200  # payload starts 200 mm above its seated pose

    @property
    def half_height(self) -> float:
        return 0.5 * self.payload_size[2]

    @property
    def anchor_xy(self) -> np.ndarray:
        """(4, 2) cable anchor offsets, identical on the end-effector and on the payload top."""
        hx = 0.5 * self.payload_size[0] - self.anchor_inset
        hy = 0.5 * self.payload_size[1] - self.anchor_inset
        return np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])

    @property
    def pin_xy(self) -> np.ndarray:
        """(4, 2) pin positions in the world (= socket centres in the payload frame)."""
        h = 0.5 * self.pin_spacing
        return np.array([[h, h], [-h, h], [-h, -h], [h, -h]])

    def seated_center_z(self) -> float:
        return self.half_height

    def hanging_ee_z(self, payload_center_z: float, cable_length: float) -> float:
        """End-effector height that holds the payload centre at ``payload_center_z`` on straight cables."""
        return payload_center_z + self.half_height + cable_length + 0.5 * self.ee_size[2]


@dataclass(frozen=True)
class PhysicalParams:
    """Per-episode physical parameters (drawn by the scenario, fixed within an episode)."""

    cable_length: float = NOMINAL_CABLE_LENGTH  # m
    payload_mass: float = NOMINAL_PAYLOAD_MASS  # kg
    cable_links: int = 4
    clearance: float = 0.015  # m, socket half-width minus pin radius
    damping_scale: float = 1.0  # multiplies CABLE_JOINT_DAMPING
    link_mass_scale: float = 1.0  # multiplies CABLE_MASS / cable_links
    stiff_cable: bool = False
    geometry: Geometry = field(default_factory=Geometry)


CABLE_MASS = 0.05  # kg per cable (wire rope plus fittings)
CABLE_JOINT_DAMPING = 0.02  # N·m·s/rad per bending hinge
CABLE_JOINT_ARMATURE = 1e-4  # kg·m^2; regularises the light links' fast bending modes
STIFF_CABLE_STIFFNESS = 5.0  # N·m/rad bending springs of the L0 "stiff" chain (not on the anchor hinge)
EE_MASS = 2.0  # kg, gravity-compensated
EE_SERVO_KP = 5.0e4  # N/m, intvelocity position servo (static sag under a 7 kg payload ≈ 1.4 mm)
EE_TRAVEL = 1.5  # m, actuator activation range about the nominal pose
PAYLOAD_FRICTION = (0.6, 0.005, 0.0001)  # sliding, torsional, rolling: the floor and every payload geom


def box_inertia(mass: float, size: tuple[float, float, float]) -> list[float]:
    """Principal moments of inertia of a uniform box (kg·m²)."""
    x, y, z = size
    return [mass * (y * y + z * z) / 12.0, mass * (x * x + z * z) / 12.0, mass * (x * x + y * y) / 12.0]
