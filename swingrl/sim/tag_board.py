"""`swingrl cameras board`: the payload's AprilTag faces as images to print at scale, and the layout to mount them.

Each face of the payload that carries tags (``cameras.tag_layout``) becomes one PNG at ``--dpi``, drawn at 1:1:
printed at that resolution without scaling, it covers the face exactly (200 × 200 mm on top, 200 × 355 mm on a
side) and every tag's black square has the size the camera model assumes. ``layout.md`` lists each tag's id, face,
size and centre in the payload frame, ``layout.json`` the same as data, for a lab's own detector.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swingrl.sim.cameras import Tag, tag_layout
from swingrl.sim.geometry import Geometry

MM_PER_INCH = 25.4


@dataclass(frozen=True)
class BoardConfig:
    out: Path = Path("results/tag_board")
    """Folder for the face images (top.png, side_+x.png, …), layout.md and layout.json."""
    dpi: int = 300
    """Print resolution: each image is drawn at 1:1 for it."""


def face_extent(face: str, geometry: Geometry) -> tuple[float, float]:
    """(width, height) of a face as printed (m): the top seen from above, a side seen from outside."""
    x, y, z = geometry.payload_size
    return {"top": (x, y), "+x": (y, z), "-x": (y, z), "+y": (x, z), "-y": (x, z)}[face]


def face_coordinates(tag: Tag, geometry: Geometry) -> np.ndarray:
    """(4, 2) corners of ``tag`` on its face's print (m from the print's top-left corner, x right, y down)."""
    x, y, z = (0.5 * s for s in geometry.payload_size)
    c = tag.corners
    if tag.face == "top":  # seen from above: right = +x, down = −y
        return np.column_stack([c[:, 0] + x, y - c[:, 1]])
    normal = tag.normal
    right = np.cross([0.0, 0.0, 1.0], normal)  # seen from outside, upright
    half_width = abs(right @ np.array([x, y, 0.0]))
    return np.column_stack([c @ right + half_width, z - c[:, 2]])


def draw_face(face: str, tags: list[Tag], geometry: Geometry, dpi: int) -> np.ndarray:
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    px = dpi / MM_PER_INCH * 1000.0  # pixels per metre
    width, height = face_extent(face, geometry)
    image = np.full((int(round(height * px)), int(round(width * px))), 255, dtype=np.uint8)
    for tag in tags:
        corners = face_coordinates(tag, geometry) * px
        left, top = corners.min(axis=0).round().astype(int)
        side = int(round(tag.size * px))
        marker = cv2.aruco.generateImageMarker(dictionary, tag.id, side)  # the black square, border included
        image[top:top + side, left:left + side] = marker
    return image


def main(cfg: BoardConfig) -> int:
    import cv2

    if cfg.dpi < 72:
        raise ValueError(f"--dpi must be at least 72 for a tag a camera can read, got {cfg.dpi}")
    geometry, tags = Geometry(), tag_layout()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, faces = [], {}
    for tag in tags:
        faces.setdefault(tag.face, []).append(tag)
        rows.append({"id": tag.id, "family": "tag36h11", "face": tag.face, "size_mm": round(1000 * tag.size, 1),
                     "center_mm": [round(1000 * v, 1) for v in tag.center],
                     "corners_mm": [[round(1000 * v, 1) for v in corner] for corner in tag.corners]})
    written = []
    for face, on_face in faces.items():
        name = "top.png" if face == "top" else f"side_{face}.png"
        if not cv2.imwrite(str(out / name), draw_face(face, on_face, geometry, cfg.dpi)):
            raise ValueError(f"--out {out}: {name} could not be written")
        written.append(name)
    (out / "layout.json").write_text(json.dumps({"dpi": cfg.dpi, "payload_mm": [1000 * s for s in
                                                                                 geometry.payload_size],
                                                 "tags": rows}, indent=2) + "\n")
    lines = [f"# Payload tags (AprilTag 36h11), printed at {cfg.dpi} dpi, 1:1", "",
             "Payload frame: origin at the block's centre, z up, x and y along its sides (mm). Print each image at "
             f"{cfg.dpi} dpi without scaling and mount it flush with its face, the top image's upper edge at +y.", "",
             "| id | face | size (mm) | centre (mm) |", "|---|---|---|---|"]
    lines += [f"| {r['id']} | {r['face']} | {r['size_mm']} | {r['center_mm']} |" for r in rows]
    (out / "layout.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {', '.join(str(out / n) for n in written)}, layout.md, layout.json")
    return 0
