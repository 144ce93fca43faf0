"""Camera images on the wire (``swingrl rig sim --cameras`` → ``swingrl rig perceive``): a JSON header line, then
the image as PNG.

Images are not :mod:`swingrl.rig.messages` (a message is at most 4 KiB of JSON); they travel under
``swingrl/<rig>/image``. The header holds ``kind`` ("image"), the schema ``version``, the ``camera`` index of the
calibration and the ``capture_stamp`` on the rig clock; the body is a greyscale or colour PNG (lossless, so the
detector reads what the renderer drew). :func:`decode_image` refuses everything else with one
:class:`~swingrl.rig.messages.MessageError`: a payload over ``MAX_IMAGE_BYTES``, a header that does not parse, a
body that is not a PNG image, a non-finite stamp.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from swingrl.rig.messages import SCHEMA_VERSION, MessageError

KIND = "image"
MAX_IMAGE_BYTES = 4 * 1024 * 1024  # a 640×480 colour PNG is well under 1 MiB
MAX_HEADER_BYTES = 512
MAX_CAMERAS = 16


@dataclass(frozen=True)
class CameraImage:
    camera: int  # index of the camera in the calibration file
    capture_stamp: float  # s, rig clock: when the image was captured
    image: np.ndarray  # (H, W) or (H, W, 3) uint8, RGB


def encode_image(camera: int, capture_stamp: float, image: np.ndarray) -> bytes:
    import cv2

    header = json.dumps({"kind": KIND, "version": SCHEMA_VERSION, "camera": int(camera),
                         "capture_stamp": float(capture_stamp), "encoding": "png"}).encode()
    pixels = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, body = cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("the image could not be encoded as PNG")
    return header + b"\n" + body.tobytes()


def decode_image(payload: bytes) -> CameraImage:
    """The image of a payload; anything else is a MessageError naming what is wrong."""
    import cv2

    if len(payload) > MAX_IMAGE_BYTES:
        raise MessageError(f"an image payload of {len(payload)} bytes; at most {MAX_IMAGE_BYTES}")
    head, newline, body = bytes(payload[:MAX_HEADER_BYTES + 1]).partition(b"\n")
    if not newline:
        raise MessageError("an image payload starts with a header line of at most "
                           f"{MAX_HEADER_BYTES} bytes")
    try:
        header = json.loads(head)
    except (ValueError, UnicodeDecodeError):
        raise MessageError("an image header that is not JSON") from None
    if not isinstance(header, dict) or header.get("kind") != KIND:
        raise MessageError("not an image header")
    if header.get("version") != SCHEMA_VERSION or isinstance(header.get("version"), bool):
        raise MessageError(f"image of schema version {header.get('version')!r}; this reads {SCHEMA_VERSION}")
    camera, stamp = header.get("camera"), header.get("capture_stamp")
    if isinstance(camera, bool) or not isinstance(camera, int) or not 0 <= camera < MAX_CAMERAS:
        raise MessageError(f"image.camera must be an index 0 … {MAX_CAMERAS - 1}, got {camera!r}")
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not math.isfinite(stamp):
        raise MessageError(f"image.capture_stamp must be a finite number, got {stamp!r}")
    if header.get("encoding") != "png":
        raise MessageError(f"image.encoding must be 'png', got {header.get('encoding')!r}")
    body = payload[len(head) + 1:]
    pixels = cv2.imdecode(np.frombuffer(body, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if len(body) else None
    if pixels is None or pixels.dtype != np.uint8 or pixels.ndim not in (2, 3) or \
            (pixels.ndim == 3 and pixels.shape[2] != 3):
        raise MessageError(f"camera {camera}: the image body is not an 8-bit grey or colour PNG")
    if pixels.ndim == 3:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB)
    return CameraImage(camera, float(stamp), pixels)
