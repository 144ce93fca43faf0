"""The plate cameras' calibration file: each camera's intrinsics, distortion and pose on the plate.

One YAML file lists the cameras in order (a camera's index in it is its index on the wire). Each entry is the
``camera_info`` YAML that ROS's ``camera_calibration`` (and tools that follow it) writes for one camera, plus the
camera's pose on the plate from a hand-eye calibration::

    cameras:
      - camera_name: camera0
        image_width: 640
        image_height: 480
        camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
        distortion_model: plumb_bob            # OpenCV's k1 k2 p1 p2 k3 (rational_polynomial: 8 values)
        distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
        T_plate_camera: {rows: 4, cols: 4, data: [...]}   # row-major; the camera's axes (OpenCV: x right,
                                                          # y down, z forward) and position (m) in the plate frame

The plate frame is the end effector's: origin at the plate's centre, axes the target frame's. ``swingrl cameras
calibration`` writes the simulated rig's three cameras in this format (what ``rig sim --cameras`` renders).
:func:`load_calibration` checks everything and raises one ValueError naming the file and the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swingrl.sim.cameras import Intrinsics, PlateCamera, plate_cameras

DISTORTION_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,), "none": (0,)}


@dataclass(frozen=True)
class CalibrationConfig:
    out: Path = Path("calibration.yaml")
    """File to write the simulated rig's three plate cameras to."""
    cameras: int = 3
    """How many of the plate's cameras (1–3: the first ones)."""


def _matrix(entry: dict, name: str, rows: int, cols: int, where: str) -> np.ndarray:
    value = entry.get(name)
    if not isinstance(value, dict) or not isinstance(value.get("data"), list):
        raise ValueError(f"{where}: {name} must be a mapping with rows, cols and a data list")
    if value.get("rows") != rows or value.get("cols") != cols or len(value["data"]) != rows * cols:
        raise ValueError(f"{where}: {name} must be {rows} x {cols} ({rows * cols} values)")
    try:
        data = np.array([float(v) for v in value["data"]])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {name} holds a value that is not a number") from None
    if not np.all(np.isfinite(data)):
        raise ValueError(f"{where}: {name} holds a value that is not finite")
    return data.reshape(rows, cols)


def _camera(entry, k: int, path: Path) -> PlateCamera:
    where = f"{path}: camera {k}"
    if not isinstance(entry, dict):
        raise ValueError(f"{where} is not a mapping")
    width, height = entry.get("image_width"), entry.get("image_height")
    if any(isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 10_000 for v in (width, height)):
        raise ValueError(f"{where}: image_width and image_height must be pixel counts, got {width!r}, {height!r}")
    k_matrix = _matrix(entry, "camera_matrix", 3, 3, where)
    if k_matrix[0, 1] != 0 or np.any(k_matrix[2] != [0, 0, 1]) or k_matrix[1, 0] != 0:
        raise ValueError(f"{where}: camera_matrix must be [fx 0 cx; 0 fy cy; 0 0 1]")
    model = entry.get("distortion_model", "none")
    if model not in DISTORTION_MODELS:
        raise ValueError(f"{where}: distortion_model must be one of {', '.join(DISTORTION_MODELS)}, got {model!r}")
    count = DISTORTION_MODELS[model][0]
    distortion = tuple(_matrix(entry, "distortion_coefficients", 1, count, where).ravel()) if count else ()
    pose = _matrix(entry, "T_plate_camera", 4, 4, where)
    rotation, position = pose[:3, :3], pose[:3, 3]
    if not np.allclose(pose[3], [0, 0, 0, 1]) or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) \
            or np.linalg.det(rotation) < 0:
        raise ValueError(f"{where}: T_plate_camera must be a rigid transform (a rotation and a translation)")
    if np.linalg.norm(position) > 2.0:
        raise ValueError(f"{where}: T_plate_camera puts the camera {np.linalg.norm(position):.2f} m from the plate "
                         "(at most 2 m: is it in millimetres?)")
    try:
        intrinsics = Intrinsics(width, height, float(k_matrix[0, 0]), float(k_matrix[1, 1]), float(k_matrix[0, 2]),
                                float(k_matrix[1, 2]), tuple(float(v) for v in distortion))
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    name = entry.get("camera_name", f"camera{k}")
    return PlateCamera(str(name), position, rotation, intrinsics)


def load_calibration(path: str | Path) -> tuple[PlateCamera, ...]:
    """The cameras of a calibration file (module docstring); ValueError in one line for anything wrong."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--calibration {path}: no such file")
    try:
        doc = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as err:
        raise ValueError(f"--calibration {path}: not YAML ({' '.join(str(err).split())[:120]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), list) or not doc["cameras"]:
        raise ValueError(f"--calibration {path}: needs a 'cameras' list with at least one camera")
    if len(doc["cameras"]) > 16:
        raise ValueError(f"--calibration {path}: at most 16 cameras, got {len(doc['cameras'])}")
    return tuple(_camera(entry, k, path) for k, entry in enumerate(doc["cameras"]))


def calibration_yaml(cameras: tuple[PlateCamera, ...]) -> str:
    import yaml

    entries = []
    for camera in cameras:
        k = camera.intrinsics
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = camera.rotation, camera.position
        model = "plumb_bob" if len(k.distortion) in (0, 5) else "rational_polynomial"
        distortion = list(k.distortion) or [0.0] * 5
        entries.append({"camera_name": camera.name, "image_width": k.width, "image_height": k.height,
                        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in k.matrix.ravel()]},
                        "distortion_model": model,
                        "distortion_coefficients": {"rows": 1, "cols": len(distortion),
                                                    "data": [float(v) for v in distortion]},
                        "T_plate_camera": {"rows": 4, "cols": 4, "data": [float(v) for v in pose.ravel()]}})
    return ("# swingrl plate-camera calibration: ROS camera_info per camera, plus its pose on the plate\n"
            + yaml.safe_dump({"cameras": entries}, sort_keys=False, default_flow_style=None))


def main(cfg: CalibrationConfig) -> int:
    cameras = plate_cameras(cfg.cameras)
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    cfg.out.write_text(calibration_yaml(cameras))
    print(f"wrote {cfg.out}: {len(cameras)} camera(s), the simulated rig's (swingrl rig sim --cameras)")
    return 0

