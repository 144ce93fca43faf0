"""Three plate cameras and the fiducial tags on the payload: the geometric camera model (paper Sec. III, Fig. 1).

The paper observes the payload with three Intel RealSense D435 cameras evenly mounted around the end-effector's
hoisting plate. This module models them from geometry alone, fast enough to run at every control step:

* **The cameras** (:func:`plate_cameras`): the D435 colour camera at 640×480, its intrinsics from the datasheet's
  field of view (:class:`Intrinsics`: 69° × 42° at 16:9; the 4:3 mode keeps the 42° vertically, so
  f = 240 px / tan 21° = 625 px and the horizontal field is 54°), three of them 120° apart on a 0.20 m radius
  around the plate's centre (just outside its 240 mm square), 15 mm below its centre, each aimed at the point
  below the plate centre where a payload on the nominal 0.5 m cables has its top face.
* **The tags** (:func:`tag_layout`): AprilTag 36h11, four 70 mm tags on the top face, one per quadrant between the
  cable anchors, and one 120 mm tag high on each side face. The cameras look down at the payload from a shallow
  angle (16° off vertical at rest), so the top face is the one every camera sees over the whole swing range; the
  four top tags let a camera keep a pose when a cable hides one. Each camera reads the side face turned towards it
  at a grazing angle (about 80° off its normal at rest). ``swingrl cameras board`` writes the tags and the layout
  to print.
* **What a camera sees** (:func:`tag_views`, :func:`observe`): every tag corner projected through the camera's
  intrinsics; a tag counts only with its four corners inside the image, its face turned towards the camera within
  ``max_view_angle_deg``, at least ``min_tag_pixels`` on its shortest side, rays cast in MuJoCo (``mj_multiRay``)
  from the camera reaching its four corners and its centre first (cables, pins, the plate and the payload itself
  occlude exactly), and no cable in front of it drawn across it (a cable across a tag breaks its black border).
  The seen corners get a shift and a scale common to the tag and each corner's own noise (:func:`noisy_corners`).
  ``swingrl cameras validate`` fitted these limits and the noise to rendered cameras read by OpenCV.
* **The pose** (:func:`estimate_pose`): the payload's pose in the plate frame by PnP (OpenCV's SQPnP) over each
  camera's seen corners, the cameras' poses fused by their corner counts.

A frame is lost when no camera sees a whole tag. Everything is SI and in the end-effector (plate) frame, whose
axes are the world's (the gantry and the arm hold the plate level).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from swingrl.levels import NOMINAL_CABLE_LENGTH
from swingrl.sim.geometry import Geometry


D435_VERTICAL_FOV_DEG = 42.0  # D435 colour camera, datasheet
D435_FOCAL = 0.5 * 480 / math.tan(math.radians(0.5 * D435_VERTICAL_FOV_DEG))  # px at 640×480


@dataclass(frozen=True)
class Intrinsics:
    """A calibrated camera as OpenCV describes it: image size, focal lengths and principal point (px; pixel
    centres at integer coordinates), and distortion coefficients (k1, k2, p1, p2[, k3 …]; empty: none). The
    default is the simulated D435 colour camera: a pinhole with its principal point at the image centre."""

    width: int = 640
    height: int = 480
    fx: float = D435_FOCAL
    fy: float = D435_FOCAL
    cx: float = 319.5
    cy: float = 239.5
    distortion: tuple[float, ...] = ()

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            raise ValueError(f"an image of {self.width} x {self.height} pixels has no pixels")
        values = (self.fx, self.fy, self.cx, self.cy, *self.distortion)
        if not all(math.isfinite(v) for v in values) or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"intrinsics need finite values and positive focal lengths, got fx={self.fx}, "
                             f"fy={self.fy}, cx={self.cx}, cy={self.cy}, distortion={self.distortion}")
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            raise ValueError(f"OpenCV takes 4, 5, 8, 12 or 14 distortion coefficients, got {len(self.distortion)}")

    @property
    def focal(self) -> float:
        """The focal length of a camera with square pixels (fx = fy)."""
        if self.fx != self.fy:
            raise ValueError(f"fx {self.fx} and fy {self.fy} differ: this camera has no single focal length")
        return self.fx

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def vertical_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.fy))

    @property
    def horizontal_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    @property
    def is_ideal(self) -> bool:
        """A pinhole without distortion, square pixels and its principal point at the centre: what a renderer
        draws."""
        return (self.fx == self.fy and self.cx == 0.5 * self.width - 0.5 and self.cy == 0.5 * self.height - 0.5
                and not any(self.distortion))


@dataclass(frozen=True)
class PlateCamera:
    """A camera fixed to the plate: its optical centre and its axes (OpenCV's: x right, y down, z forward along the
    optical axis) as the columns of ``rotation``, both in the plate frame."""

    name: str
    position: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3, 3), camera axes in the plate frame
    intrinsics: Intrinsics = field(default_factory=Intrinsics)


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """The rotation whose z column points from ``position`` at ``target``, with image "up" towards ``up``."""
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight along "up": any right angle will do
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


def plate_cameras(count: int = 3, radius: float = 0.20, below: float = 0.015, geometry: Geometry = Geometry(),
                  cable_length: float = NOMINAL_CABLE_LENGTH, first_azimuth_deg: float = 90.0,
                  intrinsics: Intrinsics = Intrinsics()) -> tuple[PlateCamera, ...]:
    """``count`` cameras evenly around the plate, each aimed at the top face of a payload hanging straight on
    ``cable_length`` cables. ``count`` 1 or 2 keeps the first of the three positions (the paper's camera-count
    question: which cameras remain)."""
    if not 1 <= count <= 3:
        raise ValueError(f"the plate carries 1 to 3 cameras, got {count}")
    aim = np.array([0.0, 0.0, -(0.5 * geometry.ee_size[2] + cable_length)])
    cameras = []
    for k in range(count):
        azimuth = math.radians(first_azimuth_deg + 120.0 * k)
        position = np.array([radius * math.cos(azimuth), radius * math.sin(azimuth), -below])
        cameras.append(PlateCamera(f"camera{k}", position, look_at(position, aim), intrinsics))
    return tuple(cameras)


@dataclass(frozen=True)
class Tag:
    """An AprilTag 36h11 marker on a payload face: its id, its side length (the black square's, m) and its four
    corners in the payload frame, in OpenCV's ArUco order (top-left, top-right, bottom-right, bottom-left, seen
    from in front of the tag)."""

    id: int
    face: str
    size: float
    corners: np.ndarray  # (4, 3)
    normal: np.ndarray = field(init=False)
    """The outward normal of the face it is printed on (from the corner order: right × down points inwards)."""

    def __post_init__(self):
        right, down = self.corners[1] - self.corners[0], self.corners[3] - self.corners[0]
        n = -np.cross(right, down)
        object.__setattr__(self, "normal", n / np.linalg.norm(n))

    @property
    def center(self) -> np.ndarray:
        return self.corners.mean(axis=0)


def _square(center: np.ndarray, right: np.ndarray, down: np.ndarray, size: float) -> np.ndarray:
    h = 0.5 * size
    return np.array([center - h * right - h * down, center + h * right - h * down, center + h * right + h * down,
                     center - h * right + h * down])


def tag_layout(geometry: Geometry = Geometry(), top_size: float = 0.070, side_size: float = 0.120,
               side_from_top: float = 0.085) -> tuple[Tag, ...]:
    """The tags on the payload (module docstring): ids 0–3 on the top face, quadrant by quadrant (+x+y, −x+y,
    −x−y, +x−y, tag centres at ±50 mm), ids 4–7 on the +x, +y, −x, −y side faces, centred ``side_from_top`` below
    the top edge."""
    hx, hy, hz = (0.5 * s for s in geometry.payload_size)
    tags = []
    q = 0.25 * geometry.payload_size[0]  # 50 mm: the quadrant centres
    for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        centre = np.array([sx * q, sy * q, hz])  # seen from above: image right = +x, image down = −y
        tags.append(Tag(k, "top", top_size, _square(centre, np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]),
                                                    top_size)))
    z = hz - side_from_top
    for k, (normal, face) in enumerate(((np.array([1.0, 0.0, 0.0]), "+x"), (np.array([0.0, 1.0, 0.0]), "+y"),
                                        (np.array([-1.0, 0.0, 0.0]), "-x"), (np.array([0.0, -1.0, 0.0]), "-y"))):
        centre = np.array([normal[0] * hx, normal[1] * hy, z])
        right = np.cross(np.array([0.0, 0.0, 1.0]), normal)  # seen from outside, upright: right = up × normal
        tags.append(Tag(4 + k, face, side_size, _square(centre, right, np.array([0.0, 0.0, -1.0]), side_size)))
    return tuple(tags)


@dataclass(frozen=True)
class CameraModelConfig:
    """The geometric camera channel's detection limits and noise; ``swingrl cameras validate`` fits them to the
    rendered cameras (docs/cameras.md)."""

    pixel_noise: float = 0.52  # px, σ of each detected corner on its own
    tag_shift_noise: float = 0.24  # px, σ per image axis of a shift common to a tag's four corners
    tag_scale_noise: float = 0.26  # px, σ of a tag's corners moving out from (or in to) its centre together
    min_tag_pixels: float = 13.0  # px, a tag's shortest side must be at least this long in the image
    max_view_angle_deg: float = 86.0  # a tag seen further off its face normal is not detected
    occlusion_tolerance: float = 0.002  # m, a ray must reach the corner to within this
    cables_break_tags: bool = True  # a cable drawn across a tag (its projected width) hides it


@dataclass(frozen=True)
class TagDetection:
    """One tag seen by one camera: the tag's id and its four corners in that camera's image (px)."""

    camera: int
    tag: int
    corners: np.ndarray  # (4, 2)


@dataclass
class PoseScene:
    """Where everything is at one instant, in the plate frame: the payload's pose, and the world pose of the plate
    (for the ray casts)."""

    payload_position: np.ndarray  # (3,) payload centre in the plate frame (m)
    payload_rotation: np.ndarray  # (3, 3) payload axes in the plate frame
    plate_position: np.ndarray  # (3,) plate centre in the world (m)


def scene_of(model: mujoco.MjModel, data: mujoco.MjData) -> PoseScene:
    """The scene of a HoistEnv model (bodies ``end_effector`` and ``payload``) in ``data``'s current state."""
    ee, payload = model.body("end_effector").id, model.body("payload").id
    plate = data.xpos[ee].copy()
    return PoseScene(data.xpos[payload] - plate, data.xmat[payload].reshape(3, 3).copy(), plate)


def project(camera: PlateCamera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (n, 2), depth along the optical axis (n,)) of plate-frame ``points`` (n, 3)."""
    local = (np.asarray(points, float) - camera.position) @ camera.rotation  # camera coordinates
    depth = local[:, 2]
    uv = local[:, :2] / np.where(depth > 1e-9, depth, np.nan)[:, None]
    k = camera.intrinsics.matrix
    return np.column_stack([k[0, 0] * uv[:, 0] + k[0, 2], k[1, 1] * uv[:, 1] + k[1, 2]]), depth


@dataclass
class TagViews:
    """What one camera sees of every tag before the detection limits (arrays over the layout's tags): the
    limits of :class:`CameraModelConfig` are thresholds on these, and ``swingrl cameras validate`` fits them."""

    pixels: np.ndarray  # (T, 4, 2) corners in the image
    inside: np.ndarray  # (T,) all four corners in the image, in front of the camera
    view_angle_deg: np.ndarray  # (T,) angle between the face's normal and the direction to the camera
    min_side: np.ndarray  # (T,) px, the tag's shortest side in the image
    in_sight: np.ndarray  # (T,) rays reach its corners and centre first (True where not cast)
    cable_crossed: np.ndarray  # (T,) a cable's projected width overlaps the tag (False where not tested)
    nearest: np.ndarray  # (T,) m, the tag's nearest corner's depth along the optical axis

    def detected(self, cfg: CameraModelConfig) -> np.ndarray:
        """(T,) bool: the tags this camera detects under ``cfg``'s limits."""
        seen = (self.inside & (self.view_angle_deg <= cfg.max_view_angle_deg) & (self.min_side >= cfg.min_tag_pixels)
                & self.in_sight)
        return seen & ~self.cable_crossed if cfg.cables_break_tags else seen


def tag_views(scene: PoseScene, camera: PlateCamera, tags: tuple[Tag, ...], cfg: CameraModelConfig | None = None,
              model: mujoco.MjModel | None = None, data: mujoco.MjData | None = None,
              occlusion_tolerance: float = CameraModelConfig.occlusion_tolerance,
              test_cables: bool = True) -> TagViews:
    """Every tag as ``camera`` sees it (:class:`TagViews`). With ``model``/``data`` the occlusion tests run (rays in
    MuJoCo; the cables' projections unless ``test_cables`` is False, for a caller that tests them itself): only for
    the tags that pass ``cfg``'s other limits, or for every tag in the image when ``cfg`` is None. Without them
    nothing occludes."""
    rotation = scene.payload_rotation
    corners = scene.payload_position + _stacked_corners(tags) @ rotation.T  # (T, 4, 3) in the plate frame
    centres = corners.mean(axis=1)
    normals = _normals(tags) @ rotation.T
    to_camera = camera.position - centres
    cos_angle = np.einsum("ij,ij->i", normals, to_camera) / np.linalg.norm(to_camera, axis=1)
    angle = np.degrees(np.arccos(np.clip(cos_angle, -1.0, 1.0)))
    pixels, depth = project(camera, corners.reshape(-1, 3))
    pixels, depth = pixels.reshape(-1, 4, 2), depth.reshape(-1, 4)
    size = np.array([camera.intrinsics.width - 1, camera.intrinsics.height - 1])
    inside = np.all((depth > 0.0)[..., None] & (pixels >= 0.0) & (pixels <= size), axis=(1, 2))
    sides = np.linalg.norm(pixels - np.roll(pixels, -1, axis=1), axis=2).min(axis=1)
    in_sight, crossed = np.ones(len(tags), dtype=bool), np.zeros(len(tags), dtype=bool)
    if model is not None:
        test = inside
        if cfg is not None:
            test = inside & (angle <= cfg.max_view_angle_deg) & (sides >= cfg.min_tag_pixels)
        candidates = np.flatnonzero(test)
        if len(candidates):  # the corners and the centre of each tag must be in sight
            points = np.concatenate([corners[candidates], centres[candidates, None]], axis=1)
            in_sight[candidates] = _reached(model, data, scene, camera, points.reshape(-1, 3),
                                            model.body("payload").id, occlusion_tolerance).reshape(-1, 5).all(axis=1)
            if test_cables and (cfg is None or cfg.cables_break_tags):
                crossed[candidates] = cables_cross(cable_segments(model, data), scene, (camera,),
                                                   np.zeros(len(candidates), dtype=np.int64), pixels[candidates],
                                                   depth[candidates].min(axis=1))
    return TagViews(pixels, inside, angle, sides, in_sight, crossed, depth.min(axis=1))


def observe(scene: PoseScene, cameras: tuple[PlateCamera, ...], tags: tuple[Tag, ...], cfg: CameraModelConfig,
            rng: np.random.Generator | None = None, model: mujoco.MjModel | None = None,
            data: mujoco.MjData | None = None, cable_ids: np.ndarray | None = None) -> list[TagDetection]:
    """Every tag every camera detects (module docstring), its corners with pixel noise from ``rng`` (None: none).
    With ``model``/``data`` the tags are tested for occlusion in MuJoCo (``cable_ids``: :func:`cable_geoms` of
    the model, when the caller keeps them); without, nothing occludes."""
    test_cables = model is not None and cfg.cables_break_tags
    views = [tag_views(scene, camera, tags, cfg, model, data, cfg.occlusion_tolerance, test_cables=False)
             for camera in cameras]
    seen = [v.detected(cfg) for v in views]
    if test_cables:  # one test for every camera's candidates at once (the per-camera arrays are tiny)
        pairs = [(c, k) for c, s in enumerate(seen) for k in np.flatnonzero(s)]
        if pairs:
            which = np.array([c for c, _ in pairs], dtype=np.int64)
            crossed = cables_cross(cable_segments(model, data, cable_ids), scene, cameras, which,
                                   np.stack([views[c].pixels[k] for c, k in pairs]),
                                   np.array([views[c].nearest[k] for c, k in pairs]))
            for (c, k), hidden in zip(pairs, crossed):
                views[c].cable_crossed[k] = hidden
                seen[c][k] = not hidden
    detections = []
    for c, view in enumerate(views):
        for k in np.flatnonzero(seen[c]):
            corners = view.pixels[k] if rng is None else noisy_corners(view.pixels[k], cfg, rng)
            detections.append(TagDetection(c, tags[k].id, corners))
    return detections


def noisy_corners(pixels: np.ndarray, cfg: CameraModelConfig, rng: np.random.Generator) -> np.ndarray:
    """A tag's four corners (4, 2) as a detector reports them: a shift and a scale common to the tag (a detector
    finds a tag's edges slightly off together: thresholding, sub-pixel refinement) plus each corner's own
    noise (``swingrl cameras validate`` measured all three)."""
    draw = rng.standard_normal(11)
    centre = pixels.mean(axis=0)
    outward = pixels - centre
    outward /= np.maximum(np.linalg.norm(outward, axis=1, keepdims=True), 1e-9)
    return (pixels + cfg.tag_shift_noise * draw[:2] + cfg.tag_scale_noise * draw[2] * outward
            + cfg.pixel_noise * draw[3:].reshape(4, 2))


def _stacked_corners(tags: tuple[Tag, ...]) -> np.ndarray:
    return np.stack([t.corners for t in tags])


def _normals(tags: tuple[Tag, ...]) -> np.ndarray:
    return np.stack([t.normal for t in tags])


def _reached(model, data, scene: PoseScene, camera: PlateCamera, points: np.ndarray, payload_body: int,
             tolerance: float) -> np.ndarray:
    """(n,) whether a ray from the camera reaches each point first (``mj_multiRay``, one call): the points lie on
    the payload's surface, so the ray's first hit must be a payload geom at the point's distance."""
    rays = points - camera.position
    distance = np.linalg.norm(rays, axis=1)
    n = len(points)
    geomid = np.zeros(n, dtype=np.int32)
    hits = np.zeros(n)
    origin = scene.plate_position + camera.position
    mujoco.mj_multiRay(model, data, origin, (rays / distance[:, None]).ravel(), None, 1, -1, geomid, hits, None,
                       n, 10.0)
    on_payload = (geomid >= 0) & (model.geom_bodyid[np.maximum(geomid, 0)] == payload_body)
    return on_payload & (np.abs(hits - distance) <= tolerance)


def cable_geoms(model: mujoco.MjModel) -> np.ndarray:
    """The ids of the cables' capsule links (the geoms of bodies named ``cable…``)."""
    capsules = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE)
    return np.array([g for g in capsules
                     if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) or "").startswith(
                         "cable")], dtype=np.int64)


def cable_segments(model: mujoco.MjModel, data: mujoco.MjData,
                   geoms: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The cables' capsule links in the world: (ends (L, 2, 3), radii (L,)); ``geoms``: :func:`cable_geoms`,
    when the caller keeps them."""
    ids = cable_geoms(model) if geoms is None else geoms
    centre = data.geom_xpos[ids]
    axis = data.geom_xmat[ids][:, 2::3] * model.geom_size[ids, 1:2]  # the capsule's z axis (column 2 of xmat)
    return np.stack([centre - axis, centre + axis], axis=1), model.geom_size[ids, 0].copy()


def cables_cross(cables: tuple[np.ndarray, np.ndarray], scene: PoseScene, cameras: tuple[PlateCamera, ...],
                 which: np.ndarray, quads: np.ndarray, quad_depth: np.ndarray) -> np.ndarray:
    """(N,) whether a cable link in front of a tag overlaps its image quad within the link's projected radius:
    ``quads`` (N, 4, 2) as seen by cameras ``which`` (N,), their nearest depths (N,). A cable across a tag breaks
    its black border, and the detector loses the tag although its corners and centre are in sight."""
    ends, radii = cables
    pixels, depth = [], []
    for camera in cameras:
        p, d = project(camera, (ends - scene.plate_position).reshape(-1, 3))
        pixels.append(p.reshape(-1, 2, 2))
        depth.append(d.reshape(-1, 2))
    pixels, depth = np.stack(pixels)[which], np.stack(depth)[which]  # (N, L, 2, 2), (N, L, 2)
    fx = np.array([c.intrinsics.fx for c in cameras])[which]
    front = np.all(depth > 1e-3, axis=2)
    radius_px = fx[:, None] * radii[None, :] / np.where(front, depth.max(axis=2), 1.0)
    nearer = front & (depth.min(axis=2) < quad_depth[:, None])  # (N, L)
    pixels = np.where(front[..., None, None], pixels, 0.0)  # links behind a camera: placeholders, masked out
    return np.any(nearer & (segment_quad_distance(pixels, quads) <= radius_px), axis=1)


def segment_quad_distance(segments: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """(T, L) distance in the image between each convex quad (T, 4, 2) and each segment, the same L segments
    (L, 2, 2) for every quad or each quad's own (T, L, 2, 2); 0 where they meet (an end inside, or the segment
    crossing an edge). All edges at once: (T, 4 edges, L segments)."""
    segments = segments[None] if segments.ndim == 3 else segments
    a, b = segments[:, None, :, 0], segments[:, None, :, 1]  # (T or 1, 1, L, 2)
    p, q = quads[:, :, None], np.roll(quads, -1, axis=1)[:, :, None]  # (T, 4, 1, 2)
    edge = q - p
    side_a, side_b = _cross2(edge, a - p), _cross2(edge, b - p)  # (T, 4, L)
    crossing = np.any((side_a * side_b < 0) & (_cross2(b - a, p - a) * _cross2(b - a, q - a) < 0), axis=1)
    inside = (np.all(side_a >= 0, axis=1) | np.all(side_a <= 0, axis=1)
              | np.all(side_b >= 0, axis=1) | np.all(side_b <= 0, axis=1))
    distance = np.minimum(np.minimum(_point_segment_distance(p, a, b), _point_segment_distance(a, p, q)),
                          _point_segment_distance(b, p, q)).min(axis=1)
    return np.where(inside | crossing, 0.0, distance)


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in the image from points to segments a–b (broadcast; the last axis is x, y)."""
    dx, dy = points[..., 0] - a[..., 0], points[..., 1] - a[..., 1]
    ex, ey = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    t = np.clip((dx * ex + dy * ey) / np.maximum(ex * ex + ey * ey, 1e-12), 0.0, 1.0)
    rx, ry = dx - t * ex, dy - t * ey
    return np.sqrt(rx * rx + ry * ry)


@dataclass(frozen=True)
class PoseEstimate:
    """The payload's pose in the plate frame from one frame's detections."""

    position: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3, 3)
    corners: int  # corners used
    cameras: int  # cameras that contributed
    rms_pixels: float  # reprojection error of each camera's own pose, over all corners


def estimate_pose(detections: list[TagDetection], cameras: tuple[PlateCamera, ...],
                  tags: tuple[Tag, ...]) -> PoseEstimate | None:
    """The payload's pose in the plate frame, fused over the cameras (module docstring); None without a detection.

    Each camera's detected corners give one pose by PnP (OpenCV's SQPnP: a global minimum, no starting guess);
    the poses are averaged weighted by their corner counts (positions; rotations averaged and projected back onto
    the rotations by SVD). One joint problem over all cameras would weigh the cameras the same way and cost a
    nonlinear fit per frame; fused per-camera solutions run at every control step of an evaluation."""
    import cv2

    by_id = {t.id: t for t in tags}
    per_camera: dict[int, tuple[list, list]] = {}
    for d in detections:
        points, pixels = per_camera.setdefault(d.camera, ([], []))
        points.append(by_id[d.tag].corners)
        pixels.append(d.corners)
    positions, rotations, weights, errors = [], [], [], []
    for c, (points, pixels) in per_camera.items():
        camera, points, pixels = cameras[c], np.concatenate(points), np.concatenate(pixels)
        ok, rvec, tvec = cv2.solvePnP(points, pixels, camera.intrinsics.matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            continue
        rotation_cam, _ = cv2.Rodrigues(rvec)
        rotation = camera.rotation @ rotation_cam  # x_plate = R_c (R x + t) + p_c
        position = camera.rotation @ tvec.ravel() + camera.position
        projected, _ = project(camera, position + points @ rotation.T)
        positions.append(position)
        rotations.append(rotation)
        weights.append(len(points))
        errors.append(np.sum((projected - pixels) ** 2))
    if not weights:
        return None
    w = np.asarray(weights, dtype=float)
    position = (w[:, None] * np.stack(positions)).sum(axis=0) / w.sum()
    u, _, vt = np.linalg.svd((w[:, None, None] * np.stack(rotations)).sum(axis=0))
    rotation = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return PoseEstimate(position, rotation, int(w.sum()), len(weights), float(np.sqrt(sum(errors) / (2 * w.sum()))))
