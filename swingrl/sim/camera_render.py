"""The plate cameras rendered: the payload's tags drawn in the rig, seen through MuJoCo's offscreen renderer.

The geometric camera model (``sim.cameras``) decides from geometry which tags a camera detects; this module makes
the pixels it stands for, so that a real detector can be run on them (``sim.tag_detection``) and the two compared
(``swingrl cameras validate``), and so that the simulated rig can publish camera images (``swingrl rig sim
--cameras``).

* **The tags** are drawn as geometry, not textures: each black cell of a 36h11 code (8 × 8 cells, the black border
  included) becomes a thin black box on its face, 0.1 mm proud of it, runs of black cells merged into one box.
  The payload's faces are white (the printed boards of ``swingrl cameras board`` cover them). Drawn this way a
  tag's corners lie exactly where ``sim.cameras.tag_layout`` puts them, with no texture-coordinate convention in
  between.
* **The cameras** are MuJoCo cameras on the end-effector body at the geometric model's poses, with its vertical
  field (MuJoCo's ``fovy``) and the renderer at its resolution: the principal point at the image centre, as in
  ``cameras.Intrinsics``. MuJoCo's camera looks along its −z with y up; OpenCV's along +z with y down.

The render model is the episode's rig (``sim.model.build_spec``) with the tags and the cameras added: the same
joints, so a simulation's ``qpos`` is its state. The decorations collide with nothing and weigh nothing.
Rendering needs offscreen GL (``sim.render.use_offscreen_gl``) selected before ``mujoco`` is imported.
"""

from __future__ import annotations

import mujoco
import numpy as np

from swingrl.sim import cameras as cam
from swingrl.sim.config import EndEffectorName, PhysicsOptions
from swingrl.sim.geometry import PhysicalParams
from swingrl.sim.model import build_spec

TAG_CELLS = 8  # a 36h11 code: 6 × 6 data cells inside a one-cell black border
DECAL_THICKNESS = 0.0005  # m, a printed tag's black cells as boxes this thick (thinner ones z-fight the face)
BOARD_RGBA = (0.92, 0.92, 0.92, 1.0)  # the printed boards' white paper


def tag_cells(tag_id: int) -> np.ndarray:
    """(8, 8) bool, True where tag ``tag_id``'s code is black; row 0 is the tag's top (corners 0 → 1)."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return cv2.aruco.generateImageMarker(dictionary, int(tag_id), TAG_CELLS, borderBits=1) < 128


def black_boxes(tag: cam.Tag) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The tag's black cells as boxes on its face: (centre (3,), half sizes (3,), axes (3, 3) as columns), in the
    payload frame. Horizontal runs of black cells are one box."""
    top_left, right_edge, down_edge = tag.corners[0], tag.corners[1] - tag.corners[0], tag.corners[3] - tag.corners[0]
    cell = tag.size / TAG_CELLS
    right, down = right_edge / np.linalg.norm(right_edge), down_edge / np.linalg.norm(down_edge)
    axes = np.column_stack([right, -down, tag.normal])  # right-handed: right × up = the face's normal
    boxes = []
    for row, line in enumerate(tag_cells(tag.id)):
        col = 0
        while col < TAG_CELLS:
            if not line[col]:
                col += 1
                continue
            end = col
            while end < TAG_CELLS and line[end]:
                end += 1
            centre = (top_left + right * cell * 0.5 * (col + end) + down * cell * (row + 0.5)
                      + tag.normal * 0.5 * DECAL_THICKNESS)
            boxes.append((centre, np.array([0.5 * cell * (end - col), 0.5 * cell, 0.5 * DECAL_THICKNESS]), axes))
            col = end
    return boxes


def _quat(axes: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(axes).ravel())
    return quat


def decorate(spec: mujoco.MjSpec, cameras: tuple[cam.PlateCamera, ...], tags: tuple[cam.Tag, ...]) -> None:
    """Add the tags (white boards, black cells) and the plate cameras to a rig's spec (module docstring)."""
    payload = spec.body("payload")
    for geom in payload.geoms:
        geom.rgba = BOARD_RGBA
    for tag in tags:
        for k, (centre, half, axes) in enumerate(black_boxes(tag)):
            payload.add_geom(name=f"tag{tag.id}_cell{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=centre,
                             quat=_quat(axes), rgba=[0.02, 0.02, 0.02, 1.0], contype=0, conaffinity=0, mass=0.0,
                             group=1)
    plate = spec.body("end_effector")
    for camera in cameras:
        right, down, forward = camera.rotation.T
        plate.add_camera(name=f"plate_{camera.name}", pos=camera.position,
                         quat=_quat(np.column_stack([right, -down, -forward])),
                         fovy=camera.intrinsics.vertical_fov_deg)
    width = max(c.intrinsics.width for c in cameras)
    height = max(c.intrinsics.height for c in cameras)
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, width)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, height)


class CameraRenderer:
    """The plate cameras' images of one episode's rig (module docstring); one per episode (its parameters)."""

    def __init__(self, physical: PhysicalParams, cameras: tuple[cam.PlateCamera, ...],
                 tags: tuple[cam.Tag, ...] | None = None, options: PhysicsOptions = PhysicsOptions(),
                 end_effector: EndEffectorName = "gantry"):
        if not all(c.intrinsics.is_ideal for c in cameras):
            raise ValueError("a rendered camera is an ideal pinhole (square pixels, centred, no distortion)")
        spec = build_spec(physical, options, end_effector)
        decorate(spec, cameras, cam.tag_layout() if tags is None else tags)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.cameras = cameras
        sizes = {(c.intrinsics.height, c.intrinsics.width) for c in cameras}
        if len(sizes) != 1:
            raise ValueError("the plate cameras must share one image size to be rendered together")
        (height, width), = sizes
        self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        self._camera_ids = [self.model.camera(f"plate_{c.name}").id for c in cameras]

    def render(self, qpos: np.ndarray) -> list[np.ndarray]:
        """One (H, W, 3) uint8 image per camera of the rig in state ``qpos`` (a simulation's own)."""
        qpos = np.asarray(qpos, dtype=float)
        if qpos.shape != (self.model.nq,):
            raise ValueError(f"qpos has shape {qpos.shape}, the rig has {self.model.nq} coordinates")
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        images = []
        for camera_id in self._camera_ids:
            self._renderer.update_scene(self.data, camera=camera_id)
            images.append(self._renderer.render().copy())
        return images

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
