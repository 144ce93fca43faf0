"""The plate cameras rendered and read by OpenCV: the renderer's cameras are the model's cameras (a tag's detected
corners land on its projected ones), the detector's bad inputs, distortion, and the validation that fits the
geometric model to them (``swingrl cameras validate``)."""

import dataclasses
import json
import numpy as np
import pytest

from conftest import HAVE_OSMESA

pytest.importorskip("cv2")
pytestmark = pytest.mark.skipif(not HAVE_OSMESA, reason="rendering needs the OSMesa library (libosmesa6)")

@pytest.fixture(scope="module")
def rendered():
    """One L4 tuning episode's rig at rest, rendered by the three plate cameras, with the model's views."""
    from swingrl.sim import cameras as cam
    from swingrl.sim.camera_render import CameraRenderer
    from swingrl.sim.env import HoistEnv

    env = HoistEnv("L4")
    env.reset(seed=0, options={"episode": 10_100})
    model, data = env.core.mj_data(0)
    cameras, tags = cam.plate_cameras(3), cam.tag_layout()
    with CameraRenderer(env.scenario.physical, cameras, tags) as renderer:
        images = renderer.render(data.qpos)
    scene = cam.scene_of(model, data)
    views = [cam.tag_views(scene, c, tags, None, model, data) for c in cameras]
    return images, views, cameras, tags, cam.observe(scene, cameras, tags, cam.CameraModelConfig(), None, model, data)


def test_the_tags_the_model_detects_are_found_at_their_projected_corners(rendered):
    """At most one tag of this frame differs (the model agrees with the detector on 98 % of the tags either finds,
    docs/results/camera_validation)."""
    from swingrl.sim.tag_detection import TagDetector

    images, views, cameras, tags, model_detections = rendered
    detector = TagDetector(tags)
    found = {}
    for c, image in enumerate(images):
        assert image.shape == (480, 640, 3) and image.dtype == np.uint8
        for d in detector.detect(image, c, cameras[c].intrinsics):
            found[(c, d.tag)] = d.corners
    expected = {(d.camera, d.tag) for d in model_detections}
    assert len(expected) >= 9 and len(expected ^ set(found)) <= 1
    for (c, tag), corners in found.items():  # the corner order too: a mirrored or rotated camera would fail
        error = np.abs(corners - views[c].pixels[tag]).max()
        assert error < (1.5 if tags[tag].face == "top" else 3.0), (c, tag, error)


def test_the_detector_refuses_images_it_cannot_read_in_one_line(rendered):
    from swingrl.sim.tag_detection import TagDetector

    images, _, cameras, tags, _ = rendered
    detector = TagDetector(tags)
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(images[0].astype(np.float32), 0)
    with pytest.raises(ValueError, match="H x W"):
        detector.detect(images[0][:, :, :2], 0)
    with pytest.raises(ValueError, match="calibrated for 640 x 480"):
        detector.detect(images[0][:240], 0, cameras[0].intrinsics)
    assert detector.detect(np.zeros((480, 640), np.uint8), 0) == []  # a black frame: nothing, no error
    only_top = TagDetector(tuple(t for t in tags if t.face == "top"))
    assert {d.tag for d in only_top.detect(images[0], 0)} <= {0, 1, 2, 3}  # ids the payload lacks are dropped


def test_a_distorted_camera_s_corners_are_undistorted_onto_its_pinhole(rendered):
    """The rendered image warped by a lens's radial distortion, read with that lens's calibration: the corners
    land where the ideal camera sees them."""
    import cv2

    from swingrl.sim.tag_detection import TagDetector

    images, views, cameras, tags, _ = rendered
    ideal = cameras[0].intrinsics
    lens = dataclasses.replace(ideal, distortion=(-0.4, 0.15, 0.0, 0.0, 0.0))
    k = ideal.matrix
    grid = np.stack(np.meshgrid(np.arange(640.0), np.arange(480.0)), axis=-1).reshape(-1, 1, 2)
    source = cv2.undistortPoints(grid, k, np.array(lens.distortion), P=k).reshape(480, 640, 2).astype(np.float32)
    warped = cv2.remap(images[0], source[..., 0], source[..., 1], cv2.INTER_LINEAR)
    detector = TagDetector(tags)
    plain = {d.tag: d.corners for d in detector.detect(warped, 0)}
    corrected = {d.tag: d.corners for d in detector.detect(warped, 0, lens)}
    top = [t for t in range(4) if t in corrected]
    assert len(top) >= 3
    for tag in top:
        assert np.abs(corrected[tag] - views[0].pixels[tag]).max() < 1.5
    assert max(np.abs(plain[t] - views[0].pixels[t]).max() for t in top if t in plain) > 3.0  # distortion matters


def test_a_renderer_refuses_a_camera_it_cannot_draw():
    from swingrl.sim import cameras as cam
    from swingrl.sim.camera_render import CameraRenderer
    from swingrl.sim.geometry import PhysicalParams

    skewed = dataclasses.replace(cam.plate_cameras(1)[0], intrinsics=cam.Intrinsics(cx=300.0))
    with pytest.raises(ValueError, match="ideal pinhole"):
        CameraRenderer(PhysicalParams(), (skewed,))


def test_validation_fits_a_model_that_agrees_with_the_detector_on_frames_it_did_not_see(tmp_path):
    from swingrl.eval import camera_validation as cv

    cfg = cv.ValidateConfig(out=tmp_path, levels=("L4",), fit_episodes=1, check_episodes=1, every=2.0)
    assert cv.main(cfg) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    check = summary["check"]["fitted"]
    assert summary["fit"]["frames"] >= 3 and summary["check"]["frames"] >= 3
    assert check["detection"]["either"] >= 0.9
    assert set(check["per_tag"]) == {str(t) for t in range(8)}
    assert sum(d["rows"] for d in check["per_tag"].values()) == check["detection"]["rows"]
    assert 0.5 < check["median_position_ratio"] < 2.0
    assert summary["check"]["fitted"]["detection"]["either"] > summary["check"]["a priori"]["detection"]["either"]
    assert (tmp_path / "errors.png").stat().st_size > 10_000 and "| fitted |" in (tmp_path / "summary.md").read_text()


def test_bad_validation_settings_are_refused_before_any_rendering(tmp_path):
    from swingrl.eval import camera_validation as cv

    for bad, says in ((dict(every=0.0), "--every"), (dict(fit_episodes=0), "at least 1"),
                      (dict(levels=("L9",)), "L9"), (dict(fit_episodes=60, check_episodes=60), "holds 100")):
        with pytest.raises(ValueError, match=says):
            cv.main(cv.ValidateConfig(out=tmp_path, **bad))
