"""`swingrl rig perceive` the way it breaks: the calibration file, the image wire format, the frame sets, the end
effector's position at a capture, and the process itself with cameras that are missing, corrupt or stop."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import HAVE_OSMESA

pytest.importorskip("cv2")
pytest.importorskip("zenoh")

from swingrl.rig import messages  # noqa: E402
from swingrl.rig.calibration import calibration_yaml, load_calibration  # noqa: E402
from swingrl.rig.images import decode_image, encode_image  # noqa: E402
from swingrl.rig.perceive import Counters, Perception, Reporter, RobotState, SimFrames, check_sources  # noqa: E402
from swingrl.sim import cameras as cam  # noqa: E402

CAMERAS = cam.plate_cameras(3)


def test_a_calibration_file_round_trips_the_model_s_cameras(tmp_path):
    path = tmp_path / "calibration.yaml"
    path.write_text(calibration_yaml(CAMERAS))
    loaded = load_calibration(path)
    assert len(loaded) == 3
    for got, want in zip(loaded, CAMERAS):
        assert np.array_equal(got.position, want.position) and np.array_equal(got.rotation, want.rotation)
        assert np.array_equal(got.intrinsics.matrix, want.intrinsics.matrix) and not any(got.intrinsics.distortion)


def _entry(**change):
    import yaml

    entry = yaml.safe_load(calibration_yaml(CAMERAS[:1]))["cameras"][0]
    entry.update(change)
    return entry


@pytest.mark.parametrize("doc, says", [
    ("cameras: [1", "not YAML"),
    ("cameras: []", "at least one camera"),
    ("just text", "'cameras' list"),
    ({"cameras": [_entry(image_width=0)]}, "pixel counts"),
    ({"cameras": [_entry(camera_matrix={"rows": 3, "cols": 3, "data": [1, 0, 0, 0, 1, 0, 0, 0]})]}, "3 x 3"),
    ({"cameras": [_entry(camera_matrix={"rows": 3, "cols": 3, "data": [625, 0, 320, 0, 625, 240, 0, 0, ".nan"]})]},
     "not finite|not a number|\\[fx 0 cx"),
    ({"cameras": [_entry(distortion_model="fisheye")]}, "distortion_model"),
    ({"cameras": [_entry(distortion_coefficients={"rows": 1, "cols": 4, "data": [0, 0, 0, 0]})]}, "1 x 5"),
    ({"cameras": [_entry(T_plate_camera={"rows": 4, "cols": 4, "data": [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0,
                                                                        0, 0, 0, 1]})]}, "rigid"),
    ({"cameras": [_entry(T_plate_camera={"rows": 4, "cols": 4, "data": [1, 0, 0, 200, 0, 1, 0, 0, 0, 0, 1, -15,
                                                                        0, 0, 0, 1]})]}, "millimetres"),
    ({"cameras": ["camera0"]}, "not a mapping"),
])
def test_a_calibration_file_that_does_not_fit_is_one_line_naming_the_file(tmp_path, doc, says):
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=says) as err:
        load_calibration(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_the_command_refuses_a_bad_calibration_or_source_in_one_line(tmp_path, capsys):
    from swingrl.cli import main as cli

    good = tmp_path / "good.yaml"
    good.write_text(calibration_yaml(CAMERAS))
    for args, says in ((["--calibration", str(tmp_path / "missing.yaml")], "no such file"),
                       (["--calibration", str(good), "--source", "device:0"], "one device:N"),
                       (["--calibration", str(good), "--source", "usb:1", "usb:2", "usb:3"], "use sim"),
                       (["--calibration", str(good), "--fps", "0"], "--fps")):
        assert cli(["rig", "perceive", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], err
    check_sources(("device:0", "file:a.mp4", "device:2"), 3)


def test_an_image_round_trips_and_every_damaged_payload_is_refused():
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 255, (48, 64), dtype=np.uint8)
    colour = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    for image in (grey, colour):
        frame = decode_image(encode_image(2, 1.5, image))
        assert frame.camera == 2 and frame.capture_stamp == 1.5 and np.array_equal(frame.image, image)
    payload = encode_image(0, 0.1, grey)
    head, _, body = payload.partition(b"\n")
    header = json.loads(head)
    bad = [b"", b"no header", payload[: len(head) + 20], head + b"\n" + b"\x89PNG garbage",
           json.dumps({**header, "camera": -1}).encode() + b"\n" + body,
           json.dumps({**header, "camera": True}).encode() + b"\n" + body,
           json.dumps({**header, "capture_stamp": math.nan}).encode() + b"\n" + body,
           json.dumps({**header, "version": 99}).encode() + b"\n" + body,
           json.dumps({**header, "encoding": "raw"}).encode() + b"\n" + body,
           json.dumps({**header, "kind": "camera"}).encode() + b"\n" + body,
           b"[" * 600 + b"\n" + body, payload + b"\0" * (5 * 1024 * 1024)]
    for damaged in bad:
        with pytest.raises(messages.MessageError):
            decode_image(damaged)


def _proprio(stamp, position, velocity=(0.0, 0.0, 0.0)):
    return messages.Proprio(stamp, tuple(position), tuple(velocity))


def test_the_end_effector_at_a_capture_is_exact_interpolated_or_carried_forward_briefly():
    robot = RobotState()
    robot.add(_proprio(1.0, (0.0, 0.0, 1.0), (0.1, 0.0, 0.0)))
    robot.add(_proprio(1.2, (0.02, 0.0, 1.0), (0.1, 0.0, 0.0)))
    assert not robot.add(_proprio(1.3, (math.nan, 0.0, 1.0)))  # refused, not stored
    assert np.allclose(robot.position_at(1.0), [0.0, 0.0, 1.0])
    assert np.allclose(robot.position_at(1.1), [0.01, 0.0, 1.0])
    assert np.allclose(robot.position_at(1.3), [0.03, 0.0, 1.0])  # 0.1 s past the newest: by its velocity
    assert robot.position_at(1.5) is None and robot.position_at(0.5) is None


def _frames():
    return SimFrames(3, gather=0.05, counters=Counters(), reporter=Reporter(stream=sys.stderr))


def test_frame_sets_gather_by_stamp_and_refuse_what_does_not_belong(capsys):
    frames = _frames()
    image = np.zeros((48, 64), np.uint8)
    for k in range(3):
        frames.on_image(encode_image(k, 0.1, image))
    stamp, images = frames.next(timeout=1.0)
    assert stamp == 0.1 and sorted(images) == [0, 1, 2]
    frames.on_image(encode_image(1, 0.2, image))  # camera 0 and 2 never send: the set goes out after gather
    stamp, images = frames.next(timeout=1.0)
    assert stamp == 0.2 and sorted(images) == [1]
    frames.on_image(encode_image(0, 0.15, image))  # older than a processed set
    frames.on_image(encode_image(5, 0.3, image))  # a camera the calibration lacks
    frames.on_image(b"garbage")
    assert frames.next(timeout=0.2) is None
    assert frames._counters.rejected == {"old stamp": 1, "unknown camera": 1, "bad image": 1}
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("swingrl rig perceive: ") for line in err)


def test_a_frame_set_without_a_usable_frame_is_a_counted_loss_never_an_error():
    robot = RobotState()
    perception = Perception(CAMERAS, robot, reporter=Reporter(stream=sys.stderr))
    black = np.zeros((480, 640), np.uint8)
    packet, record = perception.process(0.0, {0: black, 1: None, 2: np.zeros((10, 10), np.uint8)})
    assert packet is None and record["lost"] == "no tag"
    assert record["corrupt"] == [1, 2] and record["tags"] == {"0": 0}
    packet, record = perception.process(0.1, {})
    assert packet is None and record["lost"] == "no frame" and record["missing"] == [0, 1, 2]
    c = perception.counters
    assert c.frame_sets == 2 and c.lost == {"no tag": 1, "no frame": 1}
    assert c.cameras[0] == {"frames": 1, "missing": 1} and c.cameras[1] == {"corrupt": 1, "missing": 1}


needs_gl = pytest.mark.skipif(not HAVE_OSMESA, reason="rendering needs the OSMesa library (libosmesa6)")


@pytest.fixture(scope="module")
def episode_images():
    """Rendered frames of the three cameras at 6 steps of an L5 tuning episode, with the true packets' rows."""
    from swingrl.agents.methods import make_agent
    from swingrl.rollout import play
    from swingrl.sim.camera_channel import CameraRows
    from swingrl.sim.camera_render import CameraRenderer
    from swingrl.sim.env import HoistEnv

    env = HoistEnv("L5")
    out = []
    renderer = {}

    def grab():
        t = int(env.core.t[0])
        if t % 5 or len(out) >= 6:
            return
        if "r" not in renderer:
            renderer["r"] = CameraRenderer(env.scenario.physical, CAMERAS)
        model, data = env.core.mj_data(0)
        scene = cam.scene_of(model, data)
        truth = cam.PoseEstimate(scene.payload_position, scene.payload_rotation, 0, 0, 0.0)
        out.append((t * 0.1, renderer["r"].render(data.qpos), scene.plate_position.copy(),
                    CameraRows(0.35).rows(t * 0.1, truth, scene.plate_position)))

    play(env, make_agent("prior", env.level), 10_150, 0, on_step=grab)
    renderer["r"].close()
    return out


@needs_gl
def test_perception_gives_the_packet_of_the_true_pose_to_millimetres(episode_images):
    robot = RobotState()
    for stamp, _, plate, _ in episode_images:
        robot.add(_proprio(stamp, plate))
    perception = Perception(CAMERAS, robot)
    for stamp, images, _, truth in episode_images:
        packet, record = perception.process(stamp, dict(enumerate(images)))
        assert packet is not None and record["lost"] is None and packet.capture_stamp == stamp
        rows = np.array(packet.camera_entries())
        assert np.abs(rows[0:2] - truth[0:2]).max() < 0.003  # swing offset
        assert abs(rows[4] - truth[4]) < 0.005 and np.abs(rows[6:8] - truth[6:8]).max() < 0.003
        assert abs(rows[8] - truth[8]) < 0.02  # tilt (rad)
    perception = Perception(CAMERAS, RobotState())  # no proprio: the pose has no height, the packet is lost
    packet, record = perception.process(episode_images[0][0], dict(enumerate(episode_images[0][1])))
    assert packet is None and record["lost"] == "no robot state"


@needs_gl
def test_the_process_reads_files_and_counts_a_missing_and_a_stopping_camera(episode_images, tmp_path):
    """Three cameras from image sequences: camera 1's file is missing, camera 2's ends after 3 frames. The
    process runs its 6 frame sets, says each fault once, counts and logs them, and exits 0."""
    import cv2

    from swingrl.rig.simrig import free_endpoint

    for k in (0, 2):
        folder = tmp_path / f"camera{k}"
        folder.mkdir()
        for n, (_, images, _, _) in enumerate(episode_images[: 6 if k == 0 else 3]):
            cv2.imwrite(str(folder / f"frame_{n:03d}.png"), cv2.cvtColor(images[k], cv2.COLOR_RGB2BGR))
    calibration = tmp_path / "calibration.yaml"
    calibration.write_text(calibration_yaml(CAMERAS))
    log = tmp_path / "perceive.jsonl"
    done = subprocess.run([sys.executable, "-m", "swingrl.cli", "rig", "perceive", "--calibration", str(calibration),
                           "--source", f"file:{tmp_path}/camera0/frame_%03d.png", f"file:{tmp_path}/nope.mp4",
                           f"file:{tmp_path}/camera2/frame_%03d.png", "--frames", "6", "--fps", "20",
                           "--connect", free_endpoint(), "--log", str(log)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["frame_sets"] == 6
    assert summary["cameras"]["0"] == {"frames": 6} and summary["cameras"]["1"] == {"missing": 6}
    assert summary["cameras"]["2"] == {"frames": 3, "missing": 3}
    assert summary["lost"] == {"no robot state": 6}  # nobody publishes proprio here
    lines = [line for line in done.stderr.strip().splitlines()]
    assert len(lines) == 2 and "camera 1" in lines[0] and "no proprio" in lines[1], lines
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(records) == 6 and records[0]["missing"] == [1] and records[5]["missing"] == [1, 2]


@needs_gl
@pytest.mark.timeout(900)
def test_l5_through_rendered_pixels_across_three_processes(tmp_path):
    """`rig sim --cameras` renders and publishes the images, `rig perceive` turns them into packets, `rig serve`
    commands the simulated robot from them: the trial plays to its end on the perceived packets, each frame set
    whole (three images) and every one with a packet, on time."""
    from swingrl.rig.bundle import export
    from swingrl.rig.camera_trials import run_camera_trial

    bundle = export("swingrl", tmp_path / "bundle")
    result = run_camera_trial(bundle, "L5:cameras=3", 0, 0.05, tmp_path)
    seen, steps = result["perception"], result["steps"]
    assert result["ended"] == "episode" and result["failure"] is None, result
    assert result["published"]["camera"] == 0 and result["published"]["image"] == 3 * seen["frame_sets"]
    assert seen["frame_sets"] >= steps - 1 and seen["packets"] == seen["frame_sets"] and not seen["rejected"]
    assert result["controller"]["packets_used"] >= steps - 2
    assert result["commands"]["late"] + result["commands"]["missing"] <= 0.05 * steps, result["commands"]


@needs_gl
@pytest.mark.timeout(900)
def test_killing_the_perception_process_stops_the_robot_through_the_supervisor(tmp_path):
    """SIGKILL `rig perceive` mid-trial: its heartbeats stop, so the controller commands zero (mode stop) within
    the supervisor's 0.3 s plus a period, and the rig, holding no motion command, abandons the trial."""
    from swingrl.rig.bundle import export
    from swingrl.rig.camera_trials import run_camera_trial

    bundle = export("swingrl", tmp_path / "bundle")
    result = run_camera_trial(bundle, "L5:cameras=3", 0, 0.05, tmp_path, kill_perception_at=2.0)
    assert result["ended"] == "abandoned" and result["perception"] is None, result
    killed, start, dt = result["killed_at"], result["start"], 0.1
    assert start < killed
    stops = [entry for entry in result["trace"] if entry["mode"] == "stop"]
    assert stops, result["trace"][-5:]
    first_stop = start + stops[0]["step"] * dt
    assert first_stop <= killed + 0.3 + 2 * dt, (killed, first_stop)
    after = [entry for entry in result["trace"] if start + entry["step"] * dt > first_stop]
    assert after and all(entry["velocity"] == [0.0, 0.0, 0.0] for entry in after)
    assert result["controller"]["stale_stops"] >= 1


@needs_gl
def test_the_simulated_rig_renders_only_a_level_with_plate_cameras(capsys):
    from swingrl.cli import main as cli

    assert cli(["rig", "sim", "--level", "L5", "--cameras"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "L5:cameras=3" in err[0], err
