"""Tags found in camera images: OpenCV's AprilTag 36h11 detector, the pixels' counterpart of ``cameras.observe``.

The detector is OpenCV's ArUco module with the 36h11 dictionary and sub-pixel corner refinement (on the rendered
frames its corners scatter by 0.3 px against 0.5 px unrefined and 0.26 px with AprilTag's own refinement at
four times the cost; ``swingrl cameras validate`` measures it). Corners come in the layout's order (top-left,
top-right, bottom-right, bottom-left of the printed tag), and ids that the payload does not carry are dropped:
a stray tag in view is not the payload. A camera with distortion has its corners undistorted onto its own
pinhole, so ``cameras.estimate_pose`` sees an ideal camera either way.
"""

from __future__ import annotations

import numpy as np

from swingrl.sim.cameras import Intrinsics, Tag, TagDetection, tag_layout


class TagDetector:
    """Finds the payload's tags in one camera image at a time."""

    def __init__(self, tags: tuple[Tag, ...] | None = None):
        import cv2

        self._cv2 = cv2
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                                 params)
        self.ids = frozenset(t.id for t in (tag_layout() if tags is None else tags))

    def detect(self, image: np.ndarray, camera: int, intrinsics: Intrinsics | None = None) -> list[TagDetection]:
        """The payload's tags in ``image`` (H × W grey, or H × W × 3 RGB, uint8) of camera number ``camera``;
        ``intrinsics`` (when given) must match the image's size and undistorts the corners."""
        cv2 = self._cv2
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise ValueError(f"a camera image is H x W grey or H x W x 3 colour, uint8; got shape {image.shape} "
                             f"of {image.dtype}")
        if intrinsics is not None and image.shape[:2] != (intrinsics.height, intrinsics.width):
            raise ValueError(f"camera {camera} is calibrated for {intrinsics.width} x {intrinsics.height}, the image "
                             f"is {image.shape[1]} x {image.shape[0]}")
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        corners, ids, _ = self._detector.detectMarkers(grey)
        if ids is None:
            return []
        found = []
        for quad, tag_id in zip(corners, ids.ravel().tolist()):
            if tag_id not in self.ids:
                continue
            quad = quad.reshape(4, 2).astype(float)
            if intrinsics is not None and any(intrinsics.distortion):
                k = intrinsics.matrix
                quad = cv2.undistortPoints(quad[:, None], k, np.asarray(intrinsics.distortion), P=k).reshape(4, 2)
            found.append(TagDetection(camera, tag_id, quad))
        return found
