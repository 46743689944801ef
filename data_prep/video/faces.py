"""Face detectors on perspective crops.

Detectors are callables: bgr (h, w, 3) uint8 -> (boxes (N, 4) float [x, y, w, h] pixels,
scores (N,) in [0, 1]).
  * HaarDetector: OpenCV's frontal-face Haar cascade shipped in opencv-python 4.x
    (`cv2.data.haarcascades`). Score = min(1, neighbours / (2 * min_neighbors)).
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


class HaarDetector:
    def __init__(self, cascade: str = "haarcascade_frontalface_default.xml",
                 scale_factor: float = 1.1, min_neighbors: int = 4, min_size: int = 20):
        if not hasattr(cv2, "CascadeClassifier") or not hasattr(cv2, "data"):
            raise DetectorError(
                f"OpenCV {cv2.__version__} has no Haar cascades (opencv 5.x dropped them); "
                "install opencv-python-headless<5 or use --detector=yunet --yunet_model=...")
        path = cascade if os.path.isfile(cascade) else os.path.join(cv2.data.haarcascades, cascade)
        self._clf = cv2.CascadeClassifier(path)
        if self._clf.empty():
            raise DetectorError(f"could not load Haar cascade '{path}'")
        self.scale_factor, self.min_neighbors, self.min_size = scale_factor, min_neighbors, min_size

    def __call__(self, bgr: np.ndarray):
        gray = cv2.equalizeHist(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
        # Faces smaller than 1/16 of a seat crop are not the seated person: skip those scales.
        m = max(self.min_size, min(gray.shape) // 16)
        boxes, neighbours = self._clf.detectMultiScale2(
            gray, scaleFactor=self.scale_factor, minNeighbors=self.min_neighbors,
            minSize=(m, m))
        if len(boxes) == 0:
            return np.zeros((0, 4)), np.zeros(0)
        scores = np.minimum(1.0, np.asarray(neighbours, float) / (2.0 * self.min_neighbors))
        return np.asarray(boxes, float).reshape(-1, 4), scores.reshape(-1)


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

    def __call__(self, bgr: np.ndarray):
        h, w = bgr.shape[:2]
        if self._size != (w, h):
            self._det.setInputSize((w, h))
            self._size = (w, h)
        _, faces = self._det.detect(bgr)
        if faces is None or len(faces) == 0:
            return np.zeros((0, 4)), np.zeros(0)
        faces = np.asarray(faces, float)
        return faces[:, :4], np.clip(faces[:, 14], 0.0, 1.0)


def make_detector(kind: str, yunet_model: str | None = None):
    """'haar' | 'yunet' -> detector callable."""
    if kind == "haar":
        return HaarDetector()
    if kind == "yunet":
        return YuNetDetector(yunet_model or "")
    raise DetectorError(f"--detector must be 'haar' or 'yunet', got {kind!r}")


def pick_central(boxes: np.ndarray, scores: np.ndarray, crop_w: int, crop_h: int) -> int:
    """Index of the face to keep in a seat crop: highest score, ties -> nearest the centre.

    Returns -1 when there are no boxes.
    """
    if len(boxes) == 0:
        return -1
    cx = boxes[:, 0] + boxes[:, 2] / 2 - crop_w / 2
    cy = boxes[:, 1] + boxes[:, 3] / 2 - crop_h / 2
    dist = np.hypot(cx, cy) / max(crop_w, crop_h)
    return int(np.argmax(scores - 0.5 * dist))


def box_to_angles(box, theta0, phi0, fov_rad, crop_w: int, crop_h: int):
    """Face box [x, y, w, h] in a crop -> (theta, phi) of its centre and its angular width (rad)."""
    x, y, w, h = (float(b) for b in box)
    pts_x = np.array([x + w / 2 - 0.5, x - 0.5, x + w - 0.5])
    pts_y = np.full(3, y + h / 2 - 0.5)
    d = equirect.crop_pixel_to_dir(pts_x, pts_y, theta0, phi0, fov_rad, crop_w, crop_h)
    theta, phi = equirect.dir_to_angles(d[0])
    width = float(np.arccos(np.clip(d[1] @ d[2], -1.0, 1.0)))
    return float(theta), float(phi), width
