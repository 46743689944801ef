"""Finding one seat's face in each frame: a crop matched to the expected face size, candidates
gated to the seat's neighbourhood, and a frame-to-frame track.

Per seat (centre azimuth/elevation, expected face width w, all radians):
  * the seat crop is a gnomonic view centred on the seat whose resolution puts an expected face
    at `FACE_PX` pixels and whose FOV covers the neighbourhood (radius r) plus a face;
  * a candidate counts only if its score >= `MIN_SCORE`, its centre lies within r of the seat
    centre and its width is within `SIZE_RANGE` x w. r = `RADIUS_WIDTHS` x w, at most half
    the angle to the nearest other seat (so a neighbour's face is never picked);
  * the pick is the candidate nearest the track's last position (or the seat centre when the
    track is lost), ties broken by score; a pick farther than `JUMP_WIDTHS` x w from the last
    position starts a new track (a jump is a new detection, not the same face moving).
A seat without a known face width (a seats file without `face_width_deg` and nothing found
while calibrating) falls back to a wide crop (`seat_fov`) and gating by radius only.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from data_prep.video import equirect, faces

FACE_PX = 48            # expected face width in the seat crop (px)
SIZE_RANGE = (0.6, 1.7)  # accepted face width / expected width
MIN_SCORE = 0.5         # detector score a candidate needs
RADIUS_WIDTHS = 2.0     # seat neighbourhood radius in expected face widths
JUMP_WIDTHS = 1.0       # a move this far (face widths) between picks starts a new track
COAST_FRAMES = 15       # frames a lost track's position is still used as the reference
MAX_FOV = math.radians(100.0)
MIN_CROP_PX, MAX_CROP_PX = 128, 960
WIDE_CROP_PX = (160, 640)  # side of the wide crop of a seat without a known face width
SMALLEST_FACE_PX = 24   # the smallest face box the detectors look for (faces.HaarDetector)


def smallest_face(seat_fov: float) -> float:
    """The narrowest face (rad) a seat crop can find: `SMALLEST_FACE_PX` in the widest wide crop
    (`WIDE_CROP_PX[1]` px over `seat_fov` rad); 2.8° at the default 75° crop."""
    return SMALLEST_FACE_PX / WIDE_CROP_PX[1] * seat_fov


@dataclasses.dataclass(frozen=True)
class SeatView:
    """Crop geometry of one seat. Angles in radians; `size` the square crop's side (px);
    `size_range` the accepted face box width (px) in the crop, None = any."""

    theta: float
    phi: float
    face_width: float | None
    radius: float
    fov: float
    size: int
    size_range: tuple[int, int] | None

    def crop_maps(self, width: int, height: int):
        return equirect.crop_maps(width, height, self.theta, self.phi, self.fov, self.size,
                                  self.size)


def seat_view(theta: float, phi: float, face_width: float | None, nearest: float,
              frame_width: int, seat_fov: float) -> SeatView:
    """SeatView for a seat at (theta, phi) rad with expected face width (rad or None); `nearest`:
    angle (rad) to the nearest other seat; `seat_fov`: the wide crop's FOV (rad)."""
    if face_width is None:
        radius = min(0.5 * nearest, 0.4 * seat_fov)
        size = int(np.clip(equirect.native_crop_width(frame_width, seat_fov), *WIDE_CROP_PX))
        return SeatView(theta, phi, None, radius, seat_fov, size, None)
    radius = max(0.75 * face_width, min(RADIUS_WIDTHS * face_width, 0.5 * nearest))
    fov = min(MAX_FOV, 2.0 * (radius + 0.75 * face_width))
    size = FACE_PX * math.tan(fov / 2) / math.tan(face_width / 2)
    size = int(np.clip(round(size), MIN_CROP_PX, MAX_CROP_PX))
    # Pixels per radian at the crop centre -> expected face width in px.
    face_px = face_width * (size / 2) / math.tan(fov / 2)
    lo = max(12, int(SIZE_RANGE[0] * face_px))
    return SeatView(theta, phi, face_width, radius, fov, size,
                    (lo, max(lo + 1, int(math.ceil(SIZE_RANGE[1] * face_px)))))


def seat_views(azimuths, elevations, face_widths, frame_width: int, seat_fov: float):
    """One SeatView per seat (angles rad; face_widths entries rad or None)."""
    d = equirect.angles_to_dir(np.asarray(azimuths, float), np.asarray(elevations, float))
    ang = equirect.angle_between(d[:, None], d[None])
    np.fill_diagonal(ang, np.pi)
    return [seat_view(float(a), float(e), w, float(ang[i].min()), frame_width, seat_fov)
            for i, (a, e, w) in enumerate(zip(azimuths, elevations, face_widths, strict=True))]


@dataclasses.dataclass(frozen=True)
class Candidates:
    """Detections in one seat crop: boxes (N, 4) px, centre directions and widths (N,) rad,
    scores (N,), and whether each passes the seat's gates (N,) bool."""

    boxes: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    width: np.ndarray
    score: np.ndarray
    ok: np.ndarray


def candidates(view: SeatView, crop: np.ndarray, detector) -> Candidates:
    """Run `detector` on a seat crop and gate its boxes (score, neighbourhood, size)."""
    boxes, scores = detector(crop, view.size_range)
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    scores = np.asarray(scores, float).reshape(-1)
    th, ph, w = faces.boxes_to_angles(boxes, view.theta, view.phi, view.fov, view.size,
                                      view.size)
    dist = equirect.angle_between(equirect.angles_to_dir(th, ph),
                                  equirect.angles_to_dir(view.theta, view.phi))
    ok = (scores >= MIN_SCORE) & (dist <= view.radius)
    if view.face_width is not None:
        ok &= (w >= SIZE_RANGE[0] * view.face_width) & (w <= SIZE_RANGE[1] * view.face_width)
    return Candidates(boxes, th, ph, w, scores, ok)


@dataclasses.dataclass(frozen=True)
class FacePick:
    """The face picked for a seat on one frame: centre direction and width (rad), detector
    score, track id (a new id after a jump or a lost track), box in the seat crop (px)."""

    theta: float
    phi: float
    width: float
    score: float
    track: int
    box: tuple[float, float, float, float]


class SeatTracker:
    """Frame-to-frame state of one seat (reset at each chunk, so chunks are independent)."""

    def __init__(self, view: SeatView):
        self.view = view
        self.last: tuple[float, float, float] | None = None  # theta, phi, width
        self.age = 0
        self.track = -1

    def pick(self, c: Candidates) -> FacePick | None:
        """Pick among gated candidates; update the track. None when no candidate passes."""
        self.age += 1
        if self.last is not None and self.age > COAST_FRAMES:
            self.last = None
        idx = np.flatnonzero(c.ok)
        if idx.size == 0:
            return None
        ref = (self.view.theta, self.view.phi) if self.last is None else self.last[:2]
        scale = self.view.face_width or (self.last[2] if self.last else float(np.median(c.width)))
        d = equirect.angle_between(equirect.angles_to_dir(c.theta[idx], c.phi[idx]),
                                   equirect.angles_to_dir(*ref))
        j = idx[int(np.argmin(d / scale - 0.5 * c.score[idx]))]
        jump = self.last is None or (
            equirect.angle_between(equirect.angles_to_dir(c.theta[j], c.phi[j]),
                                   equirect.angles_to_dir(*self.last[:2]))
            > JUMP_WIDTHS * max(scale, self.last[2]))
        if jump:
            self.track += 1
        self.last, self.age = (float(c.theta[j]), float(c.phi[j]), float(c.width[j])), 0
        return FacePick(float(c.theta[j]), float(c.phi[j]), float(c.width[j]), float(c.score[j]),
                        self.track, tuple(float(v) for v in c.boxes[j]))
