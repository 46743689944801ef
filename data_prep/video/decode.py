"""Reading frames of a 360° video with OpenCV: open and check it, sample frames, count the frames
that decode, stand a capture at a frame; and `VideoError`, the video job's one error a user
can fix (a bad video, flag value or parts folder; the message names it).

Frames are (H, W, 3) uint8 BGR arrays of an equirectangular image (W = 2H); frame indices are
video frames from 0.
"""
from __future__ import annotations

import math
import os

import cv2
import numpy as np

from ibc_jax.errors import UserError


class VideoError(UserError):
    """A bad video, flag value or parts folder (the message names it)."""


def open_video(path: str):
    """-> (cv2.VideoCapture, fps, frame_count or -1, width, height); clear errors."""
    if not os.path.isfile(path):
        raise VideoError(f"--video '{path}' not found")
    if os.path.getsize(path) == 0:
        raise VideoError(f"--video '{path}' is empty (0 bytes): a copy or download that did not "
                         "finish?")
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise VideoError(f"--video '{path}': OpenCV cannot open it (unsupported codec/container?)")
    fps = cap.get(cv2.CAP_PROP_FPS)
    if not fps or not math.isfinite(fps) or fps <= 0:
        cap.release()
        raise VideoError(f"--video '{path}': no valid frame rate (CAP_PROP_FPS = {fps})")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or -1)
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    if w != 2 * h:
        cap.release()
        raise VideoError(f"--video '{path}': {w}x{h} is not equirectangular (needs W = 2H)")
    return cap, float(fps), n, w, h


def sample_frames(path: str, total: int, k: int) -> list[np.ndarray]:
    """`k` frames (H, W, 3) spread evenly over the first `total` frames (for seat discovery and
    face-width calibration)."""
    cap = cv2.VideoCapture(path)
    idx = np.unique(np.linspace(0, max(total - 1, 0), max(1, k)).round().astype(int))
    out = []
    for i in idx:
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
        ok, fr = cap.read()
        if ok:
            out.append(fr)
    cap.release()
    if not out:
        raise VideoError(f"--video '{path}': could not decode any frame")
    return out


def count_frames(path: str, limit: int) -> tuple[int, bool]:
    """(frames that decode in order below `limit`, whether decoding stopped at the end of the
    file): the frame count the pipeline's loop would see, for chunking a video before reading
    it."""
    cap = cv2.VideoCapture(path)
    n, eof = 0, False
    try:
        while n < limit:
            if not cap.grab():
                eof = True
                break
            n += 1
    finally:
        cap.release()
    return n, eof


def open_at(path: str, frame: int, seek: bool = True):
    """A `cv2.VideoCapture` of `path` standing at video frame `frame`: by seeking
    (`CAP_PROP_POS_FRAMES`, frame-exact in FFmpeg for constant-frame-rate streams; checked)
    or, with `seek=False` or when the seek lands elsewhere, by decoding the frames before it
    (exact for any stream). VideoError when the video has fewer frames."""
    cap = cv2.VideoCapture(path)
    if frame == 0:
        return cap
    if seek and cap.set(cv2.CAP_PROP_POS_FRAMES, frame) and \
            int(round(cap.get(cv2.CAP_PROP_POS_FRAMES))) == frame:
        return cap
    cap.release()
    cap = cv2.VideoCapture(path)
    for i in range(frame):
        if not cap.grab():
            cap.release()
            raise VideoError(f"--video '{path}': only {i} frames decode, cannot start a chunk "
                             f"at frame {frame}")
    return cap
