"""The hoisting rig as a MuJoCo model, built with ``mujoco.MjSpec``.

World frame: z up, the target at the origin. Four upright rebar pins stand on the floor at
``(±pin_spacing/2, ±pin_spacing/2)``. The payload is a rigid 200×200×355 mm block whose lower
``socket_depth`` is a plate with four square through-sockets; seated, its underside rests on the floor and
each pin stands inside its socket. Four cables hang from the corners of an end-effector plate to the
payload's top corners. Each cable is a chain of capsule links with two bending hinges per joint (twist is
irrelevant for a thin cable); the chain tip is tied to the payload by a ``connect`` equality, which closes
the four loops. The cables are parallel at rest, so the payload swings as a translating pendulum of the cable
length — the analytic reference in the physics tests.

The end-effector (by default) has three slide joints driven by ``intvelocity`` actuators: ``ctrl`` is the commanded
Cartesian velocity (m/s) and the actuator servos the joint to its integral. It is reached only through
:class:`swingrl.sim.end_effector.SlideGantry`; the limits, latency and acceleration bounds live in
:mod:`swingrl.sim.core`. With ``end_effector="iiwa14"`` the same plate hangs under the flange of a KUKA LBR iiwa 14
on a pedestal instead (:mod:`swingrl.sim.iiwa14`), reached through :class:`swingrl.sim.iiwa14.Iiwa14Arm`.

Wind is MuJoCo's inertia-box fluid model: with ``density`` set and ``viscosity`` zero every body feels a
quadratic drag ``½ ρ A_i |v_i - w_i| (v_i - w_i)`` per axis of its equivalent inertia box, relative to
``opt.wind``. The payload's inertia is that of a uniform box, so its drag areas are its true faces.
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np

from swingrl.sim import iiwa14
from swingrl.sim.config import EndEffectorName, PhysicsOptions
from swingrl.sim.geometry import (
    AIR_DENSITY,
    CABLE_JOINT_ARMATURE,
    CABLE_JOINT_DAMPING,
    CABLE_MASS,
    EE_MASS,
    EE_SERVO_KP,
    EE_TRAVEL,
    GRAVITY,
    PAYLOAD_FRICTION,
    STIFF_CABLE_STIFFNESS,
    Geometry,
    PhysicalParams,
    box_inertia,
)

__all__ = ["build_model", "build_spec"]


def _socket_plate_boxes(geom: Geometry, clearance: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (centre xy, half-size xy) tiling the payload underside minus four square sockets.

    Grid cuts at the socket edges split the footprint into 5×5 cells; the four socket cells stay empty and
    the others merge into three full-width strips and six short ones.
    """
    w = geom.pin_radius + clearance  # socket half-width
    h = 0.5 * geom.pin_spacing
    hx, hy = 0.5 * geom.payload_size[0], 0.5 * geom.payload_size[1]
    xs = np.array([-hx, -h - w, -h + w, h - w, h + w, hx])
    ys = np.array([-hy, -h - w, -h + w, h - w, h + w, hy])
    boxes = []
    for j in range(5):
        y0, y1 = ys[j], ys[j + 1]
        if j in (0, 2, 4):  # strip without sockets
            boxes.append((np.array([0.0, 0.5 * (y0 + y1)]), np.array([hx, 0.5 * (y1 - y0)])))
        else:  # strip crossing two sockets: cells 0, 2, 4
            for i in (0, 2, 4):
                x0, x1 = xs[i], xs[i + 1]
                boxes.append((np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)]), np.array([0.5 * (x1 - x0), 0.5 * (y1 - y0)])))
    return boxes


class _Rig:
    """One episode's rig as an ``MjSpec``: the structure is fixed by the cable link count, the geometry, the
    physics options and the end-effector; :meth:`apply` writes everything that depends on the rest of the
    episode's parameters (cable length, masses, damping, stiffness, clearance). ``build_model`` keeps one rig per
    structure and only re-applies and compiles it, which builds the same model as a fresh spec (a test compares
    the compiled bytes) in a quarter of the time: a trainer builds a model for every episode it starts."""

    def __init__(self, params: PhysicalParams, options: PhysicsOptions, end_effector: EndEffectorName):
        self.structure = _structure_key(params, options, end_effector)
        spec = self.spec = mujoco.MjSpec()
        spec.modelname = "swingrl_hoist"
        _set_options(spec, options)
        contact_solref = [options.contact_timeconst, 1.0]
        g = params.geometry
        _add_floor_and_pins(spec, g, contact_solref)
        self.end_effector = end_effector
        if end_effector == "iiwa14":
            ee = iiwa14.add_arm(spec, iiwa14.ARM, g.ee_size, EE_MASS, box_inertia(EE_MASS, g.ee_size))
            self.gantry = None
        else:
            ee, self.gantry = _add_end_effector(spec, g)
        self.cables = _add_cables(ee, params)
        self.payload, self.plates = _add_payload(spec, params, contact_solref, options)
        _add_pin_sensors(spec)
        # qpos0 is the nominal hanging pose; the servo activations must match it (z is an absolute coordinate),
        # so a plain mj_resetData leaves the z servo pulling towards 0. Reset to this keyframe instead.
        self.home = spec.add_key(name="home")
        if end_effector == "iiwa14":  # farther back and higher, so the whole arm is in view
            spec.worldbody.add_camera(name="side", pos=[1.3, -2.1, 1.7],
                                      xyaxes=[0.8046, 0.5939, -0.0, -0.2031, 0.2752, 0.9397])
        else:
            spec.worldbody.add_camera(name="side", pos=[1.4, -1.4, 1.05],
                                      xyaxes=[0.7071, 0.7071, -0.0, -0.1731, 0.1731, 0.9696])
        self.apply(params)

    def apply(self, params: PhysicalParams) -> None:
        """Write the values of ``params`` (of this rig's structure) into the spec."""
        if _structure_key(params, self.structure[2], self.end_effector) != self.structure:
            raise ValueError("these parameters need a rig of another structure (cable links or geometry differ)")
        _check_params(params)
        g = params.geometry
        # Nominal pose at qpos0: payload hanging at its start height above the target, cables straight.
        ee_z0 = g.hanging_ee_z(g.seated_center_z() + g.start_height, params.cable_length)
        if self.end_effector == "iiwa14":
            ee_q0 = list(iiwa14.kinematics().solve((0.0, 0.0, ee_z0), iiwa14.reference_configuration()))
            ee_act0 = ee_q0
        else:
            body, slide_z, servo_z = self.gantry
            body.pos = [0.0, 0.0, ee_z0]
            slide_z.ref = ee_z0  # slide refs equal the nominal pose: each slide's qpos is the plate's coordinate
            servo_z.actrange = [ee_z0 - EE_TRAVEL, ee_z0 + EE_TRAVEL]
            ee_q0, ee_act0 = [0.0, 0.0, ee_z0], [0.0, 0.0, ee_z0]
        _apply_cables(self.cables, params)
        _apply_payload(self.payload, self.plates, params)
        self.home.qpos = list(_nominal_qpos(params, ee_q0))
        self.home.act = ee_act0


def _structure_key(params: PhysicalParams, options: PhysicsOptions, end_effector: EndEffectorName) -> tuple:
    return (params.cable_links, params.geometry, options, end_effector)


def build_spec(params: PhysicalParams, options: PhysicsOptions = PhysicsOptions(),
               end_effector: EndEffectorName = "gantry") -> mujoco.MjSpec:
    """The rig for one episode's physical parameters, in its nominal hanging pose at qpos0 (the gantry) or at the
    "home" keyframe (both)."""
    return _Rig(params, options, end_effector).spec


def _check_params(params: PhysicalParams) -> None:
    if params.cable_links < 1:
        raise ValueError(f"cable_links must be >= 1, got {params.cable_links}")
    if not (0.05 <= params.cable_length <= 5.0):
        raise ValueError(f"cable_length {params.cable_length} m is outside the supported 0.05–5 m")
    if params.payload_mass <= 0:
        raise ValueError(f"payload_mass must be positive, got {params.payload_mass}")


def _set_options(spec: mujoco.MjSpec, options: PhysicsOptions) -> None:
    opt = spec.option
    opt.timestep = options.timestep
    opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{options.solver.upper()}")
    opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{options.integrator.upper()}")
    opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{options.cone.upper()}")
    opt.iterations = options.iterations
    opt.ls_iterations = options.ls_iterations
    opt.gravity = [0.0, 0.0, -GRAVITY]
    opt.density = AIR_DENSITY
    opt.viscosity = 0.0
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480


def _add_floor_and_pins(spec: mujoco.MjSpec, g: Geometry, contact_solref: list[float]) -> None:
    world = spec.worldbody
    world.add_light(pos=[0.5, -0.8, 2.5], dir=[-0.3, 0.5, -1.0], diffuse=[0.8, 0.8, 0.8])
    world.add_light(pos=[-1.0, 1.0, 2.0], dir=[0.5, -0.5, -1.0], diffuse=[0.4, 0.4, 0.4], castshadow=False)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05],
                   rgba=[0.55, 0.58, 0.62, 1.0], friction=list(PAYLOAD_FRICTION), solref=contact_solref)
    for k, (x, y) in enumerate(g.pin_xy):
        world.add_geom(name=f"pin{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                       size=[g.pin_radius, 0.5 * g.pin_height, 0.0], pos=[x, y, 0.5 * g.pin_height],
                       rgba=[0.45, 0.25, 0.15, 1.0], solref=contact_solref)
        world.add_site(name=f"pin{k}_top", pos=[x, y, g.pin_height], size=[0.002, 0, 0])


def _add_end_effector(spec: mujoco.MjSpec, g: Geometry):
    """The gravity-compensated plate on three slides, each driven by an ``intvelocity`` servo; returns the plate
    and (plate, z slide, z servo), whose values follow the cable length (``_Rig.apply``)."""
    ee = spec.worldbody.add_body(name="end_effector", gravcomp=1.0)
    ee.explicitinertial = True
    ee.mass = EE_MASS
    ee.inertia = box_inertia(EE_MASS, g.ee_size)
    ee.add_geom(name="ee_plate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5 * s for s in g.ee_size],
                contype=0, conaffinity=0, rgba=[0.2, 0.7, 0.3, 1.0], mass=0.0)
    handles = []
    for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1])):
        joint = ee.add_joint(name=f"ee_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
        act = spec.add_actuator(name=f"ee_v{axis_name}", target=f"ee_{axis_name}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_intvelocity(kp=EE_SERVO_KP, dampratio=1.0)
        act.actlimited = True
        act.actrange = [-EE_TRAVEL, EE_TRAVEL]  # x and y: about their zero ref; z: set by _Rig.apply
        handles.append((joint, act))
    ee.add_site(name="ee_center", pos=[0, 0, 0], size=[0.003, 0, 0])
    return ee, (ee, *handles[2])


def _add_cables(ee, params: PhysicalParams) -> list:
    """Four chains of capsule links under the plate corners, two bending hinges per joint; returns, per cable, its
    (body, hinges, geom) per link and its tip site, whose values ``_apply_cables`` writes."""
    g = params.geometry
    cables = []
    for c, (ax, ay) in enumerate(g.anchor_xy):
        parent, links = ee, []
        for k in range(params.cable_links):
            link = parent.add_body(name=f"cable{c}_link{k}")
            hinges = [link.add_joint(name=f"cable{c}_j{k}{hinge}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
                                     armature=CABLE_JOINT_ARMATURE)
                      for hinge, axis in (("a", [1, 0, 0]), ("b", [0, 1, 0]))]
            geom = link.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[g.cable_radius, 0, 0], contype=0,
                                 conaffinity=0, rgba=[0.15, 0.15, 0.15, 1.0])
            links.append((link, hinges, geom))
            parent = link
        cables.append((links, parent.add_site(name=f"cable{c}_tip", size=[0.002, 0, 0])))
    return cables


def _apply_cables(cables: list, params: PhysicalParams) -> None:
    g = params.geometry
    link_len = params.cable_length / params.cable_links
    link_mass = CABLE_MASS * params.link_mass_scale / params.cable_links
    damping = CABLE_JOINT_DAMPING * params.damping_scale
    for (links, tip), (ax, ay) in zip(cables, g.anchor_xy):
        pos = [ax, ay, -0.5 * g.ee_size[2]]
        for k, (link, hinges, geom) in enumerate(links):
            link.pos = pos
            stiffness = STIFF_CABLE_STIFFNESS if (params.stiff_cable and k > 0) else 0.0
            for hinge in hinges:
                hinge.damping = [damping, 0.0, 0.0]
                hinge.stiffness = [stiffness, 0.0, 0.0]
            geom.fromto = [0, 0, 0, 0, 0, -link_len]
            geom.mass = link_mass
            pos = [0.0, 0.0, -link_len]
        tip.pos = pos


def _add_payload(spec: mujoco.MjSpec, params: PhysicalParams, contact_solref: list[float],
                 options: PhysicsOptions):
    """The free payload block with its socket plate, and the four cable ties (``connect`` equalities); returns
    the payload body and the socket plate's boxes, whose values ``_apply_payload`` writes."""
    g = params.geometry
    payload = spec.worldbody.add_body(name="payload", pos=[0.0, 0.0, g.seated_center_z() + g.start_height])
    payload.add_freejoint(name="payload_free")
    payload.explicitinertial = True
    hx, hy, hz = 0.5 * g.payload_size[0], 0.5 * g.payload_size[1], g.half_height
    block_h = 0.5 * (g.payload_size[2] - g.socket_depth)
    payload.add_geom(name="payload_block", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, block_h],
                     pos=[0, 0, hz - block_h], mass=0.0, rgba=[0.75, 0.65, 0.35, 1.0],
                     friction=list(PAYLOAD_FRICTION), solref=contact_solref)
    plates = [payload.add_geom(name=f"payload_plate{i}", type=mujoco.mjtGeom.mjGEOM_BOX, mass=0.0,
                               rgba=[0.70, 0.60, 0.30, 1.0], friction=list(PAYLOAD_FRICTION), solref=contact_solref)
              for i in range(len(_socket_plate_boxes(g, params.clearance)))]
    for k, (x, y) in enumerate(g.pin_xy):
        payload.add_site(name=f"socket{k}_mouth", pos=[x, y, -hz], size=[0.002, 0, 0])
    for c, (ax, ay) in enumerate(g.anchor_xy):
        payload.add_site(name=f"payload_anchor{c}", pos=[ax, ay, hz], size=[0.002, 0, 0])
        eq = spec.add_equality(name=f"cable{c}_tie", type=mujoco.mjtEq.mjEQ_CONNECT,
                               objtype=mujoco.mjtObj.mjOBJ_SITE, name1=f"cable{c}_tip", name2=f"payload_anchor{c}")
        eq.solref = [options.equality_timeconst, 1.0]
        eq.solimp = [options.equality_impedance, options.equality_impedance, 0.001, 0.5, 2.0]
    payload.add_site(name="payload_center", pos=[0, 0, 0], size=[0.003, 0, 0])
    return payload, plates


def _apply_payload(payload, plates: list, params: PhysicalParams) -> None:
    g = params.geometry
    payload.mass = params.payload_mass
    payload.inertia = box_inertia(params.payload_mass, g.payload_size)
    plate_z = -g.half_height + 0.5 * g.socket_depth
    for geom, (c, half) in zip(plates, _socket_plate_boxes(g, params.clearance), strict=True):
        geom.size = [half[0], half[1], 0.5 * g.socket_depth]
        geom.pos = [c[0], c[1], plate_z]


def _add_pin_sensors(spec: mujoco.MjSpec) -> None:
    """Per-substep evidence for strict success: pin-payload contact and where each socket mouth is relative to
    its pin top. ``HoistCore.step`` records them in every substep of the rollout."""
    for k in range(4):
        spec.add_sensor(name=f"pin{k}_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_GEOM, objname=f"pin{k}",
                        reftype=mujoco.mjtObj.mjOBJ_BODY, refname="payload", intprm=[1, 0, 1])
    for k in range(4):
        spec.add_sensor(name=f"socket{k}_rel", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"socket{k}_mouth",
                        reftype=mujoco.mjtObj.mjOBJ_SITE, refname=f"pin{k}_top")


def _nominal_qpos(params: PhysicalParams, ee_q0: list[float]) -> np.ndarray:
    """The nominal pose: end-effector joints at ``ee_q0`` (the slides at their refs), straight cables, the payload
    free joint at its body pose."""
    g = params.geometry
    payload_z0 = g.seated_center_z() + g.start_height
    hinges = 2 * 4 * params.cable_links
    return np.concatenate([ee_q0, np.zeros(hinges), [0.0, 0.0, payload_z0, 1.0, 0.0, 0.0, 0.0]])


_RIGS: dict[tuple, _Rig] = {}  # one per structure; a process builds few structures (levels share their links)
_RIGS_LOCK = threading.Lock()


def build_model(params: PhysicalParams, options: PhysicsOptions = PhysicsOptions(),
                end_effector: EndEffectorName = "gantry") -> mujoco.MjModel:
    """The compiled rig for ``params``: the kept rig of its structure, with the parameters applied."""
    key = _structure_key(params, options, end_effector)
    with _RIGS_LOCK:
        rig = _RIGS.get(key)
        if rig is None:
            rig = _RIGS[key] = _Rig(params, options, end_effector)
        else:
            rig.apply(params)
        return rig.spec.compile()
