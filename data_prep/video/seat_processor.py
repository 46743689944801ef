"""The video job's work on one frame, for fixed seats: each seat's view of the equirectangular
frame (remap tables computed once), face detection in it, one track per seat
(`data_prep.video.seat_faces`), and a face-centred crop for the gaze estimator.

`SeatProcessor.detect(frame)` -> per seat, None (no face) or `(FacePick, crop)`: the pick's
direction and width in radians (world azimuth / elevation), the crop `(face_size, face_size, 3)`
BGR. `reset()` starts fresh tracks; the pipeline calls it at each chunk, so chunks are
independent (and can run on separate Beam workers).
"""
from __future__ import annotations

import math

import numpy as np

from data_prep.video import equirect, seat_faces
from data_prep.video import seats as seats_lib
from data_prep.video.decode import VideoError


class SeatProcessor:
    """Per-frame work for fixed seats: seat crops matched to each seat's face size (remap
    tables precomputed), gated detection, a track per seat (`seat_faces`), face-centred crops.
    `reset()` starts fresh tracks (called at each chunk, so chunks are independent)."""

    def __init__(self, seats: seats_lib.Seats, width: int, height: int, detector,
                 seat_fov_deg: float, face_margin: float, face_size: int, source: str = "video"):
        self.seats, self.w, self.h, self.detector = seats, width, height, detector
        self.source = source
        self.views = seat_faces.seat_views(
            seats.azimuths_rad, seats.elevations_rad,
            [seats.face_width(i) for i in range(seats.num)], width, math.radians(seat_fov_deg))
        self.maps = [v.crop_maps(width, height) for v in self.views]
        self.face_margin, self.face_size = face_margin, face_size
        self.reset()

    def reset(self) -> None:
        self.trackers = [seat_faces.SeatTracker(v) for v in self.views]

    def seat_crops(self, frame: np.ndarray) -> list[np.ndarray]:
        padded = equirect.pad_wrap(frame)
        return [equirect.remap_padded(padded, m) for m in self.maps]

    def detect(self, frame: np.ndarray):
        """-> list over seats of None or (FacePick, face crop (face_size, face_size, 3) BGR)."""
        if frame.shape[:2] != (self.h, self.w):
            raise VideoError(f"--video '{self.source}': frame size {frame.shape[1]}x"
                             f"{frame.shape[0]} changed mid-video (was {self.w}x{self.h})")
        padded = equirect.pad_wrap(frame)
        out = []
        for view, maps, tracker in zip(self.views, self.maps, self.trackers, strict=True):
            crop = equirect.remap_padded(padded, maps)
            pick = tracker.pick(seat_faces.candidates(view, crop, self.detector))
            if pick is None:
                out.append(None)
                continue
            fov = float(np.clip(pick.width * self.face_margin, math.radians(3),
                                math.radians(120)))
            fmaps = equirect.crop_maps(self.w, self.h, pick.theta, pick.phi, fov,
                                       self.face_size, self.face_size)
            out.append((pick, equirect.remap_padded(padded, fmaps)))
        return out
