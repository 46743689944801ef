"""Face detectors on perspective crops.

Detectors are callables: (bgr (h, w, 3) uint8, size_range=None) -> (boxes (N, 4) float
[x, y, w, h] pixels, scores (N,) in [0, 1]); size_range = (min, max) box width in pixels.
  * HaarDetector: OpenCV's frontal-face Haar cascades shipped in opencv-python 4.x
    (`cv2.data.haarcascades`) on a locally contrast-normalised (CLAHE) grey crop; each
    proposal is verified by a second cascade, which gives the score.
  * YuNetDetector: `cv2.FaceDetectorYN` with an ONNX model file the user supplies.
"""
from __future__ import annotations

import os

import cv2
import numpy as np

from data_prep.video import equirect
from ibc_jax.errors import UserError


class DetectorError(UserError):
    """A face detector that cannot be made: unknown kind, missing model file, OpenCV lacks it."""


# Haar proposals are verified on a window this size (px), face ~ half of it.
VERIFY_PX = 128
# Verifier neighbours at which the score saturates at 1 (faces in the synthetic benchmark
# scenes: 5th percentile 38; textured-background false positives: 95th percentile 14).
VERIFY_FULL = 40.0


def local_contrast(bgr: np.ndarray, clip: float = 2.0, tiles: int = 8) -> np.ndarray:
    """Grey image (h, w) uint8 with CLAHE (contrast-limited adaptive histogram equalisation on a
    `tiles` x `tiles` grid): a small face keeps its contrast whatever the rest of the crop is."""
    gray = bgr if bgr.ndim == 2 else cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    return cv2.createCLAHE(clipLimit=clip, tileGridSize=(tiles, tiles)).apply(gray)


def _size_limits(shape, size_range, floor: int):
    lo, hi = (floor, min(shape[:2])) if size_range is None else size_range
    lo = max(floor, int(lo))
    return lo, max(lo + 1, int(hi))


class HaarDetector:
    """OpenCV frontal-face Haar cascades (shipped with opencv-python 4.x).

    Proposals come from `haarcascade_frontalface_default` on the CLAHE-normalised grey crop
    (`local_contrast`), then each is verified by `haarcascade_frontalface_alt2` on a
    `VERIFY_PX` window centred on it (the box scaled to half the window): score =
    min(1, verifier neighbours at the centre / `VERIFY_FULL`) in [0, 1], 0 = not confirmed.
    Boxes with score 0 are dropped. A false positive of one cascade is rarely one of the
    other, so the score separates faces (~1) from textured walls (mostly < 0.35).
    """

    def __init__(self, cascade: str = "haarcascade_frontalface_default.xml",
                 verifier: str | None = "haarcascade_frontalface_alt2.xml",
                 scale_factor: float = 1.1, min_neighbors: int = 3, min_size: int = 24):
        if not hasattr(cv2, "CascadeClassifier") or not hasattr(cv2, "data"):
            raise DetectorError(
                f"OpenCV {cv2.__version__} has no Haar cascades (opencv 5.x dropped them); "
                "install opencv-python-headless<5 or use --detector=yunet --yunet_model=...")
        self._clf = self._load(cascade)
        self._verify = self._load(verifier) if verifier else None
        self.scale_factor, self.min_neighbors, self.min_size = scale_factor, min_neighbors, min_size

    @staticmethod
    def _load(name: str):
        path = name if os.path.isfile(name) else os.path.join(cv2.data.haarcascades, name)
        clf = cv2.CascadeClassifier(path)
        if clf.empty():
            raise DetectorError(f"could not load Haar cascade '{path}'")
        return clf

    def __call__(self, bgr: np.ndarray, size_range=None):
        """bgr (h, w, 3) uint8 -> (boxes (N, 4) [x, y, w, h] px, scores (N,) in (0, 1]).
        size_range: (min, max) face box width in px to look for (default: 24 .. crop size)."""
        gray = local_contrast(bgr)
        lo, hi = _size_limits(gray.shape, size_range, self.min_size)
        boxes, neighbours = self._clf.detectMultiScale2(
            gray, scaleFactor=self.scale_factor, minNeighbors=self.min_neighbors,
            minSize=(lo, lo), maxSize=(hi, hi))
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        if self._verify is None:
            scores = np.minimum(1.0, np.asarray(neighbours, float).reshape(-1) / 20.0)
        else:
            scores = np.array([self.verify(gray, b) for b in boxes])
        keep = scores > 0
        return boxes[keep], scores[keep].reshape(-1)

    def verify(self, gray: np.ndarray, box) -> float:
        """Second-cascade score in [0, 1] of one box [x, y, w, h] (px) in a grey crop."""
        x, y, w, h = (float(v) for v in box)
        s = VERIFY_PX / (2.0 * w)
        c = VERIFY_PX / 2.0
        m = np.array([[s, 0.0, c - s * (x + w / 2)], [0.0, s, c - s * (y + h / 2)]])
        win = cv2.warpAffine(gray, m, (VERIFY_PX, VERIFY_PX), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        vb, vn = self._verify.detectMultiScale2(
            win, scaleFactor=1.05, minNeighbors=1, minSize=(VERIFY_PX * 5 // 16,) * 2,
            maxSize=(VERIFY_PX * 13 // 16,) * 2)
        vb = np.asarray(vb, float).reshape(-1, 4)
        if not len(vb):
            return 0.0
        off = np.hypot(vb[:, 0] + vb[:, 2] / 2 - c, vb[:, 1] + vb[:, 3] / 2 - c)
        near = off < VERIFY_PX / 8
        if not near.any():
            return 0.0
        return float(min(1.0, np.asarray(vn, float).reshape(-1)[near].max() / VERIFY_FULL))


class YuNetDetector:
    def __init__(self, model_path: str, score_threshold: float = 0.6):
        if not model_path or not os.path.isfile(model_path):
            raise DetectorError(
                f"--yunet_model '{model_path}' not found: YuNet needs a user-supplied ONNX file "
                "(e.g. face_detection_yunet_2023mar.onnx)")
        if not hasattr(cv2, "FaceDetectorYN"):
            raise DetectorError(f"OpenCV {cv2.__version__} lacks cv2.FaceDetectorYN")
        self._det = cv2.FaceDetectorYN.create(model_path, "", (320, 320), score_threshold)
        self._size = None

    def __call__(self, bgr: np.ndarray, size_range=None):
        """bgr (h, w, 3) uint8 -> (boxes (N, 4) [x, y, w, h] px, scores (N,) in [0, 1]); boxes
        outside size_range (min, max width px) are dropped."""
        h, w = bgr.shape[:2]
        if self._size != (w, h):
            self._det.setInputSize((w, h))
            self._size = (w, h)
        _, faces = self._det.detect(bgr)
        if faces is None or len(faces) == 0:
            return np.zeros((0, 4)), np.zeros(0)
        faces = np.asarray(faces, float)
        lo, hi = _size_limits(bgr.shape, size_range, 1)
        keep = (faces[:, 2] >= lo) & (faces[:, 2] <= hi)
        return faces[keep, :4], np.clip(faces[keep, 14], 0.0, 1.0)


def make_detector(kind: str, yunet_model: str | None = None):
    """'haar' | 'yunet' -> detector callable."""
    if kind == "haar":
        return HaarDetector()
    if kind == "yunet":
        return YuNetDetector(yunet_model or "")
    raise DetectorError(f"--detector must be 'haar' or 'yunet', got {kind!r}")


def boxes_to_angles(boxes, theta0, phi0, fov_rad, crop_w: int, crop_h: int):
    """Face boxes (N, 4) [x, y, w, h] px in a crop looking at (theta0, phi0) rad with horizontal
    FOV `fov_rad` -> (theta (N,), phi (N,)) of the box centres and their angular widths (N,)
    (the angle between the left and right edge midpoints), all radians."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    x, y, w, h = b.T
    cy = y + h / 2 - 0.5
    px = np.stack([x + w / 2 - 0.5, x - 0.5, x + w - 0.5], -1)
    d = equirect.crop_pixel_to_dir(px, np.repeat(cy[:, None], 3, 1), theta0, phi0, fov_rad,
                                   crop_w, crop_h)
    theta, phi = equirect.dir_to_angles(d[:, 0])
    return theta, phi, equirect.angle_between(d[:, 1], d[:, 2])


def box_to_angles(box, theta0, phi0, fov_rad, crop_w: int, crop_h: int):
    """One face box [x, y, w, h] -> (theta, phi, width) floats, radians (`boxes_to_angles`)."""
    theta, phi, width = boxes_to_angles(np.asarray(box, float)[None], theta0, phi0, fov_rad,
                                        crop_w, crop_h)
    return float(theta[0]), float(phi[0]), float(width[0])
