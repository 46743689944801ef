"""Synthetic 360° frames with a real face (skimage astronaut) at known seats."""
from __future__ import annotations

import cv2
import numpy as np

from data_prep.video import equirect as eq

# Haar finds the astronaut's face at x 177..272, y 66..161 of the 512x512 image; this patch
# (inside the rows 0-220, cols 140-330 region) is centred on that face.
FACE_ROWS = slice(14, 214)
FACE_COLS = slice(125, 325)


def face_patch_bgr() -> np.ndarray:
    from skimage import data

    rgb = data.astronaut()[FACE_ROWS, FACE_COLS]
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)


def background(width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    vs, us = np.mgrid[0:height, 0:width]
    th, ph = eq.pixel_to_angles(us, vs, width, height)
    base = 110 + 30 * np.sin(3 * th) + 40 * ph
    img = np.stack([base, base * 0.9 + 10, base * 0.8 + 20], -1)
    img = img + rng.normal(0, 3, (height, width, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def frame_with_faces(width, height, azimuths_deg, elevations_deg=None, fov_deg=60.0, seed=0,
                     patch=None):
    """Equirect BGR frame with the face patch rendered by inverse gnomonic projection."""
    patch = face_patch_bgr() if patch is None else patch
    el = elevations_deg if elevations_deg is not None else [0.0] * len(azimuths_deg)
    fr = background(width, height, seed)
    for a, e in zip(azimuths_deg, el, strict=False):
        fr = eq.paste_perspective(fr, patch, np.deg2rad(a), np.deg2rad(e), np.deg2rad(fov_deg))
    return fr


def write_video(path, frames, fps=10.0, fourcc="MJPG"):
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    if not vw.isOpened():
        raise RuntimeError(f"cannot open VideoWriter for {path}")
    for f in frames:
        vw.write(f)
    vw.release()
