"""The KUKA LBR iiwa 14 R820 carrying the cable-anchor plate: its MuJoCo model and its Cartesian velocity interface.

The paper's simulation moves the end-effector with an iiwa14 at 10 Hz Cartesian velocity. This module models the
arm from its datasheet (link lengths, joint ranges and speeds; primitive geometry and plausible link masses, no
meshes) and drives it behind the :class:`swingrl.sim.end_effector.EndEffector` interface, so the task code is the
same as with the slide gantry:

* **Model** (:func:`add_arm`). A pedestal-mounted base, seven hinge joints with the datasheet ranges, and the
  end-effector plate rigidly under the flange. Each joint is driven by an ``intvelocity`` servo (``ctrl`` = joint
  velocity, the activation integrates it to the joint position target and is clamped inside the joint range
  minus a margin), like the gantry's slides; the servo's damping is the joint's own damping, which MuJoCo's Euler
  integrator treats implicitly, so the servos can be stiff at the 4 ms timestep. The links are gravity
  compensated (the robot's controller does that); the payload is not. Arm geoms do not collide.
* **Differential IK** (:class:`Iiwa14Arm`), once per control period, where the gantry writes its velocity
  servos: damped least squares on MuJoCo's own site Jacobian of the plate (``mj_jacSite`` on a small arm-only
  model), a 6-D task — the executed Cartesian velocity plus a correction towards the integrated reference, and
  holding the plate level with the flange pointing down at a fixed yaw — and a posture term in the null space
  (the elbow's swivel) towards the reference configuration. A joint whose target would leave its range (less a
  margin; A4 and A6 also stay on their bent side of zero, away from the elbow and wrist singularities) is held at
  its bound and the task is solved again with the other joints; then the joint velocity vector is scaled as a
  whole to the datasheet speeds (its direction kept). The IK works on the servo targets (the activations), as a
  robot's joint position interface does; the servos' lag and sag under the payload are the arm's tracking
  dynamics, measured by ``tests/test_arm.py``.
* **Saturation.** The Cartesian reference (the integral of the executed command) is projected into the arm's
  workspace — the wrist 0.45–0.80 m from the shoulder and at least 0.30 m in front of axis 1 — and never leads
  the plate by more than ``max_reference_lead``: a command out of the workspace stops the arm at its boundary
  (it slides along it), and a reversed command moves it back at once.

Why MuJoCo's Jacobians rather than a library such as ``mink``: one 6×7 DLS solve per control step needs nothing
that MuJoCo does not already have (the Jacobian, a Cholesky solve), adds no dependency, and keeps every operation
in MuJoCo's C functions and plain floats, so an episode is the same on every CPU (NumPy/LAPACK kernels change with
the SIMD level). ``mink`` solves a QP per step (with velocity and position limits as constraints), which the
closed-form clamping here replaces at a fraction of the cost.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from swingrl.sim.geometry import EE_MASS, Geometry, box_inertia  # the plate is the gantry's plate

__all__ = ["ARM", "ArmKinematics", "Iiwa14", "Iiwa14Arm", "add_arm", "servo_gains"]

JOINTS = tuple(f"iiwa_a{k}" for k in range(1, 8))
ACTUATORS = tuple(f"iiwa_v{k}" for k in range(1, 8))


@dataclass(frozen=True)
class Iiwa14:
    """Everything about the arm, in SI units but for the datasheet's degrees.

    Kinematics, ranges, speeds and rated payload are the LBR iiwa 14 R820 datasheet's; link masses, radii and
    reflected rotor inertias (armature) are plausible values of ours (the robot weighs about 30 kg with its base).
    """

    base_to_a2: float = 0.36  # m, base mounting face to axis 2
    a2_to_a4: float = 0.42  # m
    a4_to_a6: float = 0.40  # m
    a6_to_flange: float = 0.126  # m
    joint_range_deg: tuple[float, ...] = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)  # ± per axis
    joint_speed_deg: tuple[float, ...] = (85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)  # °/s per axis
    rated_payload: float = 14.0  # kg
    link_mass: tuple[float, ...] = (4.0, 4.0, 3.0, 2.7, 1.7, 1.8, 0.3)  # kg, the link each axis moves
    base_mass: float = 5.0  # kg (fixed)
    link_radius: tuple[float, ...] = (0.070, 0.070, 0.065, 0.065, 0.060, 0.055, 0.045)  # m, capsule radii
    armature: tuple[float, ...] = (0.5, 0.5, 0.3, 0.3, 0.1, 0.1, 0.1)  # kg·m², reflected rotor inertia
    # Base on a 0.82 m pedestal, 0.62 m from the target along -x, facing it: axis 2 (the shoulder) at z = 1.18 m.
    # Over every start and target of L0–L5 (the plate within 0.15 m of the target, 0.77–1.17 m high) the
    # shoulder-to-wrist distance stays in 0.48–0.77 m of the 0.82 m reach: A4 between −42° and −109° (range ±120°,
    # 0 = stretched), A6 (the wrist) between 29° and 74°, the wrist at least 0.47 m in front of axis 1
    # (tests/test_arm.py checks the ladder's starts; see docs/arm.md, "Base placement").
    base_pos: tuple[float, float, float] = (-0.62, 0.0, 0.82)  # m, world position of the base mounting face
    servo_bandwidth: float = 200.0  # rad/s, each joint servo's natural frequency (critically damped)
    limit_margin_deg: float = 5.0  # joint targets stay this far inside the datasheet ranges
    elbow_max_deg: float = -15.0  # A4 targets stay at or below this (bent; the shoulder-wrist distance ≤ 0.811 m)
    wrist_min_deg: float = 10.0  # A6 targets stay at or above this (bent)
    speed_fraction: float = 0.95  # joint velocity commands stay below this fraction of the datasheet speeds, which
    # leaves the servos' transients room: measured joint speeds stay below the datasheet's (tests/test_arm.py)
    ik_damping: float = 0.01  # λ of damped least squares (m and rad)
    orientation_gain: float = 1.0  # fraction of the orientation error corrected per control period
    posture_gain: float = 0.5  # 1/s, null-space pull towards the home configuration
    # The Cartesian workspace the reference is held in (wrist centre relative to the shoulder, axis 2): every start
    # and target of L0–L5 lies inside it (0.47–0.77 m from the shoulder, at least 0.47 m in front of it).
    min_forward: float = 0.30  # m in front of axis 1, along +x (towards the target)
    min_reach: float = 0.45  # m (A4 ≈ −114°)
    max_reach: float = 0.80  # m (A4 ≈ −25°; 0.82 m is the arm stretched)
    max_reference_lead: float = 0.02  # m, the reference stays this close to the servo targets' plate (anti-windup)
    ik_tolerance: float = 1e-10  # placement IK: position (m) and orientation (rad) residual

    @property
    def joint_range(self) -> np.ndarray:
        return np.radians(self.joint_range_deg)

    @property
    def target_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) rad: where the servo targets may go. The datasheet ranges less the margin, and A4 and A6 on
        one side of zero: the elbow never straightens (A4 = 0, the elbow singularity at full reach) and the wrist
        never lines A5 up with A7 (A6 = 0), so the arm keeps its elbow-up, wrist-bent branch."""
        high = np.radians(np.asarray(self.joint_range_deg) - self.limit_margin_deg)
        low = -high
        high[3] = math.radians(self.elbow_max_deg)
        low[5] = math.radians(self.wrist_min_deg)
        return low, high

    @property
    def joint_speed(self) -> np.ndarray:
        return np.radians(self.joint_speed_deg)


ARM = Iiwa14()

# Axis directions in each link's frame at the zero configuration (the arm straight up): A1, A3, A5, A7 turn about
# the link axis, A2, A4, A6 bend it (A4 the other way, as on the robot).
_AXES = ((0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1))
_A1_HEIGHT = 0.1575  # m above the mounting face; A1's position along its own axis changes no kinematics
_A7_OFFSET = 0.060  # m from A6 to A7 along the link; likewise free
# The plate frame is the flange frame turned over about y: with the flange pointing down in the arm's plane
# (elbow up, facing +x) the plate is level and world-aligned.
PLATE_QUAT = (0.0, 0.0, 1.0, 0.0)


def _link_offsets(arm: Iiwa14) -> list[float]:
    """Body origin of each link above its parent's along the (straight) arm: A1 … A7, then the flange."""
    half_upper, half_fore = 0.5 * arm.a2_to_a4, 0.5 * arm.a4_to_a6  # A3, A5 sit half-way along their links
    return [_A1_HEIGHT, arm.base_to_a2 - _A1_HEIGHT, half_upper, half_upper, half_fore, half_fore, _A7_OFFSET,
            arm.a6_to_flange - _A7_OFFSET]


def add_arm(spec: mujoco.MjSpec, arm: Iiwa14, plate_size, plate_mass: float, plate_inertia,
            gains: tuple[np.ndarray, np.ndarray] | None = None, pedestal: bool = True):
    """Add the pedestal, the arm and its servos to ``spec``; return the plate body (named ``end_effector``, with
    geom ``ee_plate`` and site ``ee_center`` as on the gantry) for the cables to hang from.

    ``gains`` = (kp, damping) per joint (default: :func:`servo_gains`); the kinematics-only model that computes
    them passes zeros."""
    kp, damping = gains if gains is not None else servo_gains(arm)
    world = spec.worldbody
    bx, by, bz = arm.base_pos
    grey, orange = [0.85, 0.86, 0.88, 1.0], [0.95, 0.45, 0.10, 1.0]
    if pedestal:
        world.add_geom(name="iiwa_pedestal", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.12, 0.5 * bz, 0.0],
                       pos=[bx, by, 0.5 * bz], contype=0, conaffinity=0, rgba=[0.3, 0.3, 0.32, 1.0])
    base = world.add_body(name="iiwa_base", pos=[bx, by, bz])
    base.add_geom(name="iiwa_base_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.11, 0.5 * _A1_HEIGHT, 0.0],
                  pos=[0, 0, 0.5 * _A1_HEIGHT], mass=arm.base_mass, contype=0, conaffinity=0, rgba=grey)
    offsets = _link_offsets(arm)
    angle_unit = math.degrees(1.0) if spec.compiler.degree else 1.0  # joint ranges follow the compiler's unit
    parent = base
    lo, (target_low, target_high) = arm.joint_range, arm.target_range
    for k in range(7):
        link = parent.add_body(name=f"iiwa_link{k + 1}", pos=[0, 0, offsets[k]], gravcomp=1.0)
        link.add_joint(name=JOINTS[k], type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(_AXES[k]), limited=True,
                       range=[-lo[k] * angle_unit, lo[k] * angle_unit], damping=float(damping[k]),
                       armature=arm.armature[k])
        length = offsets[k + 1]
        link.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, length],
                      size=[arm.link_radius[k], 0, 0], mass=arm.link_mass[k], contype=0, conaffinity=0,
                      rgba=orange if k in (1, 3, 5) else grey)
        act = spec.add_actuator(name=ACTUATORS[k], target=JOINTS[k], trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_intvelocity(kp=float(kp[k]), kv=0.0)
        act.actlimited = True
        act.actrange = [target_low[k], target_high[k]]
        act.ctrllimited = True
        act.ctrlrange = [-arm.joint_speed[k], arm.joint_speed[k]]
        parent = link
    parent.add_site(name="iiwa_flange", pos=[0, 0, offsets[7]], size=[0.003, 0, 0])
    plate = parent.add_body(name="end_effector", pos=[0, 0, offsets[7] + 0.5 * plate_size[2]], quat=list(PLATE_QUAT),
                            gravcomp=1.0)
    plate.explicitinertial = True
    plate.mass = plate_mass
    plate.inertia = list(plate_inertia)
    plate.add_geom(name="ee_plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5 * s for s in plate_size],
                   contype=0, conaffinity=0, rgba=[0.2, 0.7, 0.3, 1.0], mass=0.0)
    plate.add_site(name="ee_center", pos=[0, 0, 0], size=[0.003, 0, 0])
    return plate


# ---------------------------------------------------------------------------------------------- kinematics
class ArmKinematics:
    """Forward kinematics and the plate Jacobian of the arm alone (a small MjModel of the same bodies), and the
    placement IK. One instance serves every simulation: it holds no per-simulation state."""

    def __init__(self, arm: Iiwa14 = ARM):
        g = Geometry()
        spec = mujoco.MjSpec()
        spec.modelname = "iiwa14_kinematics"
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO
        add_arm(spec, arm, g.ee_size, EE_MASS, box_inertia(EE_MASS, g.ee_size), gains=(np.zeros(7), np.zeros(7)),
                pedestal=False)
        self.arm = arm
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.site = self.model.site("ee_center").id
        self.jac = np.zeros((6, self.model.nv))  # rows 0-2 translational, 3-5 rotational
        self.jacp, self.jacr = self.jac[:3], self.jac[3:]  # contiguous views: mj_jacSite writes into jac
        self._quat = np.empty(4)

    def forward(self, q, jacobian: bool = True) -> None:
        """Kinematics at joint positions ``q``; then ``data.site_xpos``/``site_xmat`` and ``jac`` are current."""
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        if jacobian:
            mujoco.mj_comPos(self.model, d)
            mujoco.mj_jacSite(self.model, d, self.jacp, self.jacr, self.site)

    def position(self, q) -> np.ndarray:
        self.forward(q, jacobian=False)
        return self.data.site_xpos[self.site].copy()

    def pose_error(self, target: np.ndarray) -> np.ndarray:
        """6-D error (position, rotation vector) from the current plate pose to ``target`` with the plate level at
        zero yaw (world-aligned), after :meth:`forward`."""
        e = np.empty(6)
        e[:3] = target - self.data.site_xpos[self.site]
        e[3:] = level_error(self.data.site_xmat[self.site], self._quat)
        return e

    def solve(self, target, seed) -> np.ndarray:
        """Joint positions that put the plate centre at ``target``, level, at zero yaw (Newton steps of damped least
        squares from ``seed``; a ValueError if they do not converge: the target is out of reach)."""
        q = np.array(seed, dtype=float)
        target = np.asarray(target, dtype=float)
        a = np.empty((6, 6))
        y = np.empty(6)
        dq = np.empty(7)
        for _ in range(100):
            self.forward(q)
            e = self.pose_error(target)
            if max(abs(x) for x in e.tolist()) < self.arm.ik_tolerance:
                return q
            _dls(self.jac, e, 1e-6, a, y, dq)
            q += dq
        raise ValueError(f"iiwa14: no joint configuration puts the plate at {target.tolist()} (out of reach)")


def level_error(xmat: np.ndarray, quat: np.ndarray | None = None) -> np.ndarray:
    """Rotation vector (world frame, to first order) that turns a frame with rotation matrix ``xmat`` (9,
    row-major) back to the world axes: −2·sign(w)·(x, y, z) of its unit quaternion (MuJoCo's mju_mat2Quat)."""
    quat = np.empty(4) if quat is None else quat
    mujoco.mju_mat2Quat(quat, xmat)
    w, x, y, z = quat.tolist()
    k = -2.0 if w >= 0.0 else 2.0
    return np.array([k * x, k * y, k * z])


def _dls(jac: np.ndarray, rhs: np.ndarray, damping: float, a: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
    """out = Jᵀ (J Jᵀ + λ² I)⁻¹ rhs, with MuJoCo's matrix functions and Cholesky solve (the same bits on every CPU)."""
    mujoco.mju_mulMatMatT(a, jac, jac)
    a.flat[::7] += damping * damping  # the diagonal
    mujoco.mju_cholFactor(a, 0.0)
    mujoco.mju_cholSolve(y, a, rhs)
    mujoco.mju_mulMatTVec(out, jac, y)


@functools.lru_cache(maxsize=None)
def kinematics(arm: Iiwa14 = ARM) -> ArmKinematics:
    return ArmKinematics(arm)


REFERENCE_POSITION = (0.0, 0.0, 1.065)  # m, the plate over the target at the mid start height (L = 0.5 m)
_SEED = np.radians([0.0, 45.0, 0.0, -85.0, 0.0, 50.0, 0.0])  # elbow up, wrist bent: near the solution


@functools.lru_cache(maxsize=None)
def reference_configuration(arm: Iiwa14 = ARM) -> tuple[float, ...]:
    """The joint configuration with the plate level over the target at the mid start height: the IK's posture
    target, the seed of every placement, and where the servo gains are computed."""
    return tuple(kinematics(arm).solve(REFERENCE_POSITION, _SEED).tolist())


@functools.lru_cache(maxsize=None)
def servo_gains(arm: Iiwa14 = ARM) -> tuple[np.ndarray, np.ndarray]:
    """(kp in N·m/rad, damping in N·m·s/rad) per joint: natural frequency ``servo_bandwidth``, critically damped,
    on the joint's own inertia (mass-matrix diagonal, armature included, plate included) at the reference
    configuration. Constants of the arm, not of an episode."""
    kin = ArmKinematics(arm)
    d = kin.data
    d.qpos[:] = reference_configuration(arm)
    mujoco.mj_forward(kin.model, d)
    full = np.zeros((kin.model.nv, kin.model.nv))
    mujoco.mj_fullM(kin.model, d, full)
    inertia = np.diag(full).copy()
    w = arm.servo_bandwidth
    return inertia * w * w, 2.0 * inertia * w


# ---------------------------------------------------------------------------------------------- the interface
class Iiwa14Arm:
    """The arm behind :class:`swingrl.sim.end_effector.EndEffector`: Cartesian velocity in, joint servos out."""

    def __init__(self, model: mujoco.MjModel, control_dt: float, arm: Iiwa14 = ARM):
        self.arm = arm
        self.dt = float(control_dt)
        joints = [model.joint(name) for name in JOINTS]
        actuators = [model.actuator(name) for name in ACTUATORS]
        self.qpos_adr = [int(j.qposadr[0]) for j in joints]
        self.dof_adr = [int(j.dofadr[0]) for j in joints]
        self.ctrl_adr = np.array([int(a.id) for a in actuators])
        self.act_adr = np.array([int(a.actadr[0]) for a in actuators])
        self.kin = kinematics(arm)
        self.q_ref = np.array(reference_configuration(arm))
        self.speed = arm.joint_speed * arm.speed_fraction
        self.target_low, self.target_high = arm.target_range
        self.reference = np.zeros((0, 3))  # per simulation: the integrated Cartesian reference of the plate
        self._act = None
        self._v = np.empty(3)
        bx, by, bz = arm.base_pos
        self._shoulder = (bx, by, bz + arm.base_to_a2)
        self._wrist_above_plate = arm.a6_to_flange + float(model.geom("ee_plate").size[2])  # flange + half plate
        self._a, self._y, self._qdot = np.empty((6, 6)), np.empty(6), np.empty(7)

    def home(self, model: mujoco.MjModel) -> np.ndarray:
        return self.kin.position(model.key("home").qpos[self.qpos_adr])

    def bind(self, batch) -> None:
        self._act = batch.bind("act")
        self.reference = np.zeros((batch.nsim, 3))

    def place(self, i: int, qpos: np.ndarray, act: np.ndarray, position: np.ndarray) -> None:
        q = self.kin.solve(position, self.q_ref)
        qpos[self.qpos_adr] = q
        act[self.act_adr] = q  # servo targets = current joints: no initial jerk
        self.reference[i] = position

    def kinematics(self, qpos, qvel) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        kin = self.kin
        kin.forward([qpos[a] for a in self.qpos_adr])
        x, y, z = kin.data.site_xpos[kin.site].tolist()
        mujoco.mju_mulMatVec(self._v, kin.jacp, np.array([qvel[a] for a in self.dof_adr]))
        vx, vy, vz = self._v.tolist()
        return (x, y, z), (vx, vy, vz)

    def command(self, ctrl: np.ndarray, velocity: np.ndarray, ids: np.ndarray) -> None:
        for k, i in enumerate(ids.tolist()):
            ctrl[k, self.ctrl_adr] = self.joint_velocity(i, self._act[i, self.act_adr], velocity[k])

    def joint_velocity(self, i: int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Joint velocities (rad/s) for one control period that move simulation i's plate by ``v``·dt from its
        reference, level, at zero yaw, from servo targets ``q``; within the speed and target limits."""
        arm, kin, dt = self.arm, self.kin, self.dt
        kin.forward(q)
        px, py, pz = kin.data.site_xpos[kin.site].tolist()
        rx, ry, rz = self.reference[i].tolist()
        lx, ly, lz = rx - px, ry - py, rz - pz  # how far the targets' plate is behind the reference
        lead = math.sqrt(lx * lx + ly * ly + lz * lz)
        if lead > arm.max_reference_lead:  # unreachable or saturated: the reference waits at the boundary
            k = arm.max_reference_lead / lead
            lx, ly, lz = lx * k, ly * k, lz * k
        vx, vy, vz = v.tolist()
        rx, ry, rz = self._workspace(px + lx + vx * dt, py + ly + vy * dt, pz + lz + vz * dt)
        self.reference[i] = (rx, ry, rz)
        ex, ey, ez = rx - px, ry - py, rz - pz  # the displacement that ends the period on the reference
        mujoco.mju_mat2Quat(kin._quat, kin.data.site_xmat[kin.site])
        w, x, y, z = kin._quat.tolist()
        g = (-2.0 if w >= 0.0 else 2.0) * arm.orientation_gain / dt  # rotation vector back to level, per period
        rhs = np.array([ex / dt, ey / dt, ez / dt, g * x, g * y, g * z])
        posture = (self.q_ref - q) * arm.posture_gain
        low, high = (self.target_low - q) / dt, (self.target_high - q) / dt  # no target beyond its range
        qdot = self._solve(kin.jac, rhs, posture)
        if ((qdot < low) | (qdot > high)).any():  # fix those joints at their bounds, solve again for the others
            qdot = self._solve_clamped(kin.jac, rhs, posture, qdot, low, high)
        scale = float((np.abs(qdot) / self.speed).max())
        if scale > 1.0:  # the whole vector, so the Cartesian direction is kept (and every bound still holds)
            qdot = qdot / scale
        return qdot

    def _workspace(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """The nearest plate position (approximately: alternating projections) whose wrist centre lies in the arm's
        workspace: at least ``min_forward`` in front of axis 1 (no shoulder singularity, never behind the base) and
        ``min_reach`` … ``max_reach`` from the shoulder (A4 inside its bounds)."""
        arm = self.arm
        sx, sy, sz = self._shoulder
        ux, uy, uz = x - sx, y - sy, z + self._wrist_above_plate - sz
        for _ in range(3):
            ux = max(ux, arm.min_forward)
            d = math.sqrt(ux * ux + uy * uy + uz * uz)
            if arm.min_reach <= d <= arm.max_reach and ux >= arm.min_forward:
                break
            k = min(max(d, arm.min_reach), arm.max_reach) / d
            ux, uy, uz = ux * k, uy * k, uz * k
        return sx + ux, sy + uy, sz + uz - self._wrist_above_plate

    def _solve(self, jac: np.ndarray, rhs: np.ndarray, posture: np.ndarray) -> np.ndarray:
        """q̇ = q̇_n + J⁺(ẋ − J q̇_n): the task by damped least squares, the posture pull q̇_n in its null space."""
        mujoco.mju_mulMatVec(self._y, jac, posture)
        _dls(jac, rhs - self._y, self.arm.ik_damping, self._a, self._y, self._qdot)
        return self._qdot + posture

    def _solve_clamped(self, jac, rhs, posture, qdot, low, high) -> np.ndarray:
        """The joints that would leave their ranges move only to their bounds; the others take the task up (their
        Jacobian columns alone), so height and level are kept while a reachable direction remains."""
        free = np.ones(7)
        fixed = np.zeros(7)
        for _ in range(7):
            over = ((qdot < low) | (qdot > high)) & (free > 0.0)
            if not over.any():
                break
            fixed[over] = np.minimum(np.maximum(qdot, low), high)[over]
            free[over] = 0.0
            jf = jac * free  # zeroed columns: DLS gives those joints no motion
            mujoco.mju_mulMatVec(self._y, jac, fixed)
            qdot = self._solve(jf, rhs - self._y, posture * free) + fixed
        return np.minimum(np.maximum(qdot, low), high)
