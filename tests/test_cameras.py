"""The geometric camera model: the D435 intrinsics, the cameras' placement, the tag layout, what a camera sees
(image bounds, facing, size, occlusion by ray casts) and the pose recovered by PnP."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from swingrl.sim import cameras as cam
from swingrl.sim.geometry import Geometry

CAMERAS, TAGS, CFG = cam.plate_cameras(), cam.tag_layout(), cam.CameraModelConfig()
HANG = np.array([0.0, 0.0, -(0.01 + 0.5 + Geometry().half_height)])  # payload centre below the plate at rest


def _rotation(tilt_x: float = 0.0, tilt_y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (f(a) for a in (tilt_x, tilt_y, yaw) for f in (math.cos, math.sin))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _scene(offset=(0.0, 0.0), **angles) -> cam.PoseScene:
    return cam.PoseScene(HANG + [*offset, 0.0], _rotation(**angles), np.array([0.0, 0.0, 1.5]))


def test_the_d435_colour_camera_at_640x480_from_its_datasheet_field_of_view():
    k = cam.Intrinsics()
    assert k.focal == pytest.approx(240 / math.tan(math.radians(21)), abs=1e-9) and 625 < k.focal < 626
    assert k.horizontal_fov_deg == pytest.approx(54.2, abs=0.1)
    camera = CAMERAS[0]
    axis = camera.position + 0.7 * camera.rotation[:, 2]  # on the optical axis: the principal point
    (u, v), = cam.project(camera, axis[None])[0]
    assert (u, v) == pytest.approx((319.5, 239.5), abs=1e-9)
    right = axis + 0.07 * camera.rotation[:, 0]  # 7 cm to the right at 0.7 m: f · 0.1 px
    assert cam.project(camera, right[None])[0][0, 0] == pytest.approx(319.5 + 0.1 * k.focal, abs=1e-9)


def test_three_cameras_evenly_around_the_plate_aimed_at_the_resting_top_face():
    positions = np.stack([c.position for c in CAMERAS])
    assert np.allclose(np.linalg.norm(positions[:, :2], axis=1), 0.20)
    angles = sorted(math.degrees(math.atan2(y, x)) % 360 for x, y, _ in positions)
    assert np.allclose(np.diff(angles), 120.0)
    top = HANG + [0, 0, Geometry().half_height]
    for c in CAMERAS:
        assert np.allclose(c.rotation.T @ c.rotation, np.eye(3))
        ray = (top - c.position) / np.linalg.norm(top - c.position)
        assert ray @ c.rotation[:, 2] == pytest.approx(1.0)
    assert [c.name for c in cam.plate_cameras(count=2)] == ["camera0", "camera1"]
    with pytest.raises(ValueError, match="1 to 3"):
        cam.plate_cameras(count=4)


def test_the_tags_lie_on_the_payload_faces_facing_out_and_clear_of_the_cable_anchors():
    g = Geometry()
    half = np.array(g.payload_size) / 2
    assert [t.id for t in TAGS] == list(range(8))
    for tag in TAGS:
        assert np.all(np.abs(tag.corners) <= half + 1e-12)
        axis = np.argmax(np.abs(tag.normal))
        assert np.allclose(np.abs(tag.normal), np.eye(3)[axis])
        assert np.allclose(tag.corners[:, axis], np.sign(tag.normal[axis]) * half[axis])  # on its face
        side = np.linalg.norm(tag.corners[1] - tag.corners[0])
        assert side == pytest.approx(tag.size)
    top = [t for t in TAGS if t.face == "top"]
    assert len(top) == 4 and all(np.allclose(t.normal, [0, 0, 1]) for t in top)
    anchors = g.anchor_xy
    for tag in top:  # every top tag keeps 5 mm from each cable anchor's 2 mm cable
        gap = min(np.linalg.norm(np.clip(a, tag.corners[:, :2].min(0), tag.corners[:, :2].max(0)) - a)
                  for a in anchors)
        assert gap >= 0.005


SIDE_AT_REST = {(0, 5), (1, 6), (2, 4)}  # (camera, side tag) read at rest, at a grazing angle


def test_at_rest_every_camera_sees_the_four_top_tags_and_the_side_tag_turned_to_it_at_a_grazing_angle():
    """Cameras at +y, 210° and 330° face the +y, −x and +x side faces: tags 5, 6 and 4, seen past 70° off their
    normal (within the 86° the rendered detector still reads, docs/cameras.md)."""
    detections = cam.observe(_scene(), CAMERAS, TAGS, CFG)
    seen = {(d.camera, d.tag) for d in detections}
    assert seen == {(c, t) for c in range(3) for t in range(4)} | SIDE_AT_REST
    for c, tag in SIDE_AT_REST:
        assert 70.0 < cam.tag_views(_scene(), CAMERAS[c], TAGS).view_angle_deg[tag] < CFG.max_view_angle_deg


@pytest.mark.parametrize("offset", [(0.10, 0.0), (-0.10, 0.0), (0.0, 0.10), (0.07, -0.07), (-0.05, -0.09)])
def test_over_the_swing_range_every_camera_sees_some_tag(offset):
    for angles in ({}, {"tilt_x": 0.08}, {"tilt_y": -0.08, "yaw": 0.5}):
        seen = {d.camera for d in cam.observe(_scene(offset, **angles), CAMERAS, TAGS, CFG)}
        assert seen == {0, 1, 2}, (offset, angles)


def test_a_side_tag_comes_into_view_when_its_face_tilts_up_towards_a_camera():
    """Camera 0 sits at +y: with the payload swung 0.1 m towards it, the +y face is edge-on (90°) and unread;
    tilted up 0.3 rad towards it (70°), it turns into the image and is read."""
    assert CAMERAS[0].position[1] > 0
    assert 5 not in {d.tag for d in cam.observe(_scene((0.0, 0.1)), CAMERAS[:1], TAGS, CFG)}
    assert 5 in {d.tag for d in cam.observe(_scene((0.0, 0.1), tilt_x=0.3), CAMERAS[:1], TAGS, CFG)}


def test_limits_drop_tags_seen_too_small_too_obliquely_or_outside_the_image():
    strict = cam.CameraModelConfig(min_tag_pixels=200.0)
    assert cam.observe(_scene(), CAMERAS, TAGS, strict) == []
    narrow = cam.CameraModelConfig(max_view_angle_deg=5.0)
    assert cam.observe(_scene(), CAMERAS, TAGS, narrow) == []
    far_off = _scene((0.6, 0.0))  # 0.6 m to the side: out of every camera's 54° × 42° field
    assert cam.observe(far_off, CAMERAS, TAGS, CFG) == []
    edge = _scene((0.25, 0.0))  # partly in view: only whole tags inside the image count
    for d in cam.observe(edge, CAMERAS, TAGS, CFG):
        assert np.all((d.corners >= 0) & (d.corners <= [639, 479]))


PLATE_AT = np.array([0.0, 0.0, 1.5])
RIG_WITH = """
<mujoco>
  <worldbody>
    <body name="end_effector" pos="{plate[0]} {plate[1]} {plate[2]}"/>
    <body name="payload" pos="{payload[0]} {payload[1]} {payload[2]}">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.1775" mass="6"/>
    </body>
    {extra}
  </worldbody>
</mujoco>
"""


def _rig_with(extra: str) -> tuple[mujoco.MjModel, mujoco.MjData, cam.PoseScene]:
    """A plate at PLATE_AT with the payload hanging straight below it, and one more body (``extra``, MJCF)."""
    model = mujoco.MjModel.from_xml_string(RIG_WITH.format(plate=PLATE_AT, payload=PLATE_AT + HANG, extra=extra))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return model, data, cam.scene_of(model, data)


def _in_world(point_in_plate_frame: np.ndarray) -> str:
    return " ".join(str(v) for v in PLATE_AT + point_in_plate_frame)


def test_a_ray_cast_hides_exactly_the_tag_behind_an_occluder():
    """A 2 cm ball on the line from camera 0 to the centre of top tag 0: that camera loses tag 0 only."""
    camera = CAMERAS[0]
    ball = camera.position + 0.5 * (HANG + TAGS[0].center - camera.position)
    sphere = '<body name="occluder" pos="{}"><geom type="sphere" size="0.02" contype="0" conaffinity="0"/></body>'
    model, data, scene = _rig_with(sphere.format(_in_world(ball)))
    seen = {(d.camera, d.tag) for d in cam.observe(scene, CAMERAS, TAGS, CFG, model=model, data=data)}
    assert seen == ({(c, t) for c in range(3) for t in range(4)} | SIDE_AT_REST) - {(0, 0)}
    model, data, scene = _rig_with(sphere.format(_in_world(ball + [0.2, 0.0, 0.0])))  # out of the line of sight
    assert len(cam.observe(scene, CAMERAS, TAGS, CFG, model=model, data=data)) == 15


def test_pnp_recovers_the_pose_exactly_without_noise_and_to_a_millimetre_with_it():
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(20):
        scene = _scene(tuple(rng.uniform(-0.08, 0.08, 2)), tilt_x=rng.uniform(-0.1, 0.1),
                       tilt_y=rng.uniform(-0.1, 0.1), yaw=rng.uniform(-0.5, 0.5))
        exact = cam.estimate_pose(cam.observe(scene, CAMERAS, TAGS, CFG), CAMERAS, TAGS)
        assert np.allclose(exact.position, scene.payload_position, atol=1e-7)
        assert np.allclose(exact.rotation, scene.payload_rotation, atol=1e-7)
        noisy = cam.estimate_pose(cam.observe(scene, CAMERAS, TAGS, CFG, rng), CAMERAS, TAGS)
        errors.append(np.linalg.norm(noisy.position - scene.payload_position))
        assert noisy.cameras == 3 and 0.0 < noisy.rms_pixels < 3 * CFG.pixel_noise
    assert np.median(errors) < 0.001
    one = cam.estimate_pose(cam.observe(_scene(), CAMERAS[:1], TAGS, CFG), CAMERAS[:1], TAGS)
    assert one.cameras == 1 and np.allclose(one.position, _scene().payload_position, atol=1e-7)
    assert cam.estimate_pose([], CAMERAS, TAGS) is None


def test_the_printed_board_is_read_back_with_the_layouts_ids_corners_and_sizes(tmp_path):
    """Every face image, detected with OpenCV's AprilTag 36h11 detector, gives the model's tags at the model's
    corners (the corner order included) at the print's scale."""
    import cv2

    from swingrl.cli import main as cli
    from swingrl.sim.tag_board import MM_PER_INCH, face_coordinates

    assert cli(["cameras", "board", "--out", str(tmp_path), "--dpi", "150"]) == 0
    px_per_m = 150 / MM_PER_INCH * 1000
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    found = {}
    for name, face in (("top.png", "top"), ("side_+x.png", "+x"), ("side_+y.png", "+y"), ("side_-x.png", "-x"),
                       ("side_-y.png", "-y")):
        image = cv2.imread(str(tmp_path / name), cv2.IMREAD_GRAYSCALE)
        width, height = Geometry().payload_size[0], Geometry().payload_size[2 if face != "top" else 1]
        assert image.shape == (round(height * px_per_m), round(width * px_per_m))
        corners, ids, _ = detector.detectMarkers(image)
        for c, i in zip(corners, ids.ravel()):
            found[int(i)] = (face, c.reshape(4, 2))
    assert sorted(found) == [t.id for t in TAGS]
    for tag in TAGS:
        face, corners = found[tag.id]
        assert face == tag.face
        np.testing.assert_allclose(corners, face_coordinates(tag, Geometry()) * px_per_m, atol=2.0)
    layout = json.loads((tmp_path / "layout.json").read_text())
    assert [r["size_mm"] for r in layout["tags"]] == [1000 * t.size for t in TAGS]


def test_the_model_s_defaults_are_the_committed_fit():
    """The geometric channel's limits and noise are the ones `swingrl cameras validate` fitted (docs/cameras.md)."""
    from swingrl.sim.cameras import CameraModelConfig

    summary = Path(__file__).resolve().parents[1] / "docs" / "results" / "camera_validation" / "summary.json"
    fitted = json.loads(summary.read_text())["fit"]["model"]
    assert dataclasses.asdict(CameraModelConfig()) == fitted


def test_a_cable_drawn_across_a_tag_hides_it_though_its_corners_and_centre_are_in_sight():
    """A 2 mm cable halfway between camera 0 and top tag 0, across the tag a quarter of the way from its centre to
    its edge: no ray to the corners or the centre touches it, but the detector loses a tag whose border a cable
    breaks (docs/results/camera_validation), so the model does too; without the cable test it would not."""
    camera = CAMERAS[0]
    tag0 = TAGS[0]
    quarter = tag0.center + 0.25 * (tag0.corners[0] - tag0.corners[3]) / 2  # towards the tag's top edge
    cable = camera.position + 0.5 * (HANG + quarter - camera.position)
    model, data, scene = _rig_with(f'<body name="cable0_link0" pos="{_in_world(cable)}"><geom type="capsule" '
                                   'size="0.002" fromto="-0.012 0 0 0.012 0 0" contype="0" conaffinity="0"/></body>')
    views = cam.tag_views(scene, camera, TAGS, None, model, data)
    assert views.in_sight[0] and views.cable_crossed[0] and not views.cable_crossed[1:4].any()
    seen = {(d.camera, d.tag) for d in cam.observe(scene, CAMERAS[:1], TAGS, CFG, model=model, data=data)}
    assert (0, 0) not in seen and {(0, 1), (0, 2), (0, 3)} <= seen
    blind_to_cables = dataclasses.replace(CFG, cables_break_tags=False)
    assert (0, 0) in {(d.camera, d.tag) for d in cam.observe(scene, CAMERAS[:1], TAGS, blind_to_cables, model=model,
                                                            data=data)}
