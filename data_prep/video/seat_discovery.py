"""Seats found in the video itself, when no seats file is given: faces are detected all around
sampled equirectangular frames (`detect_faces_360`: `SCAN_VIEWS` views at the horizon),
detections are clustered by direction (azimuth and elevation, radians), and a cluster must be
seen in `min_fraction` of the frames. Two nearby clusters (within `SAME_TRACK_WIDTHS` face
widths) that are (almost) never seen on the same frame are one person moving (the same track)
and are joined; of two clusters seen together but closer than `seats.MIN_FACE_GAP` face widths
(closer than two faces can be), the weaker is dropped. `discover_seats` returns the `Seats`
with their face widths; `calibrate_face_widths` measures the widths a seats file leaves out.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from data_prep.video import equirect, faces, seat_faces
from data_prep.video.seats import MIN_FACE_GAP, Seats, SeatsError

SCAN_VIEWS = 8                   # views around the horizon, 45° apart
SCAN_FOV = math.radians(90.0)    # each view's horizontal (and vertical) FOV
MAX_SCAN_PX = 768                # scan views are at most this wide (px); finer is downsampled
MIN_SCAN_FACE_PX = 24            # smallest face box the scan looks for (px)
SAME_TRACK_WIDTHS = 4.0          # clusters this close (face widths) that never co-occur ...
SAME_TRACK_COOCCURRENCE = 0.2    # ... (on <= this fraction of frames) are one moving person
LINK_WIDTHS = 1.0                # a detection joins a cluster within this many face widths
SIZE_RATIO = (0.6, 1.7)          # ... and of a width within this ratio of the cluster's


@dataclasses.dataclass(frozen=True)
class Detections:
    """Faces found around sampled frames: per detection azimuth, elevation, width (rad), score
    in [0, 1] and the sampled frame's index; all (N,)."""

    theta: np.ndarray
    phi: np.ndarray
    width: np.ndarray
    score: np.ndarray
    frame: np.ndarray

    @property
    def dirs(self) -> np.ndarray:
        return equirect.angles_to_dir(self.theta, self.phi)


def scan_size(frame_width: int) -> int:
    """Side (px) of the scan views: native resolution, capped at MAX_SCAN_PX."""
    return int(min(MAX_SCAN_PX, max(256, equirect.native_crop_width(frame_width, SCAN_FOV))))


def detect_faces_360(frame: np.ndarray, detector, min_score: float = 0.5):
    """Faces all around an equirect frame (H, W, 3): `SCAN_VIEWS` overlapping 90° views at the
    horizon. A face seen in two views is kept once (the higher score). Returns
    (theta, phi, width, score) arrays (N,), radians / [0, 1], scores >= min_score."""
    h, w = frame.shape[:2]
    if w != 2 * h:
        raise SeatsError(f"equirect frame must have W = 2H, got {w}x{h}")
    size = scan_size(w)
    padded = equirect.pad_wrap(frame)
    out = []
    for k in range(SCAN_VIEWS):
        th0 = float(equirect.wrap_angle(2 * math.pi * k / SCAN_VIEWS))
        crop = equirect.remap_padded(padded, equirect.crop_maps(w, h, th0, 0.0, SCAN_FOV,
                                                                size, size))
        boxes, scores = detector(crop, (MIN_SCAN_FACE_PX, size // 3))
        if len(boxes):
            th, ph, wd = faces.boxes_to_angles(boxes, th0, 0.0, SCAN_FOV, size, size)
            out.append(np.stack([th, ph, wd, np.asarray(scores, float)], -1))
    d = np.concatenate(out) if out else np.zeros((0, 4))
    d = d[d[:, 3] >= min_score]
    d = d[np.argsort(-d[:, 3], kind="stable")]
    dirs = equirect.angles_to_dir(d[:, 0], d[:, 1])
    keep = []
    for i in range(len(d)):  # greedy non-maximum suppression across the views
        if all(equirect.angle_between(dirs[i], dirs[j]) > 0.5 * max(d[i, 2], d[j, 2])
               for j in keep):
            keep.append(i)
    d = d[keep]
    return d[:, 0], d[:, 1], d[:, 2], d[:, 3]


def scan_frames(frames, detector, min_score: float = 0.5) -> tuple[Detections, int]:
    """`detect_faces_360` over sampled frames -> (Detections, number of frames)."""
    rows = []
    for i, fr in enumerate(frames):
        th, ph, wd, sc = detect_faces_360(fr, detector, min_score)
        rows.append(np.stack([th, ph, wd, sc, np.full(len(th), i)], -1))
    if not rows:
        raise SeatsError("seat discovery: no frames")
    d = np.concatenate(rows)
    return Detections(d[:, 0], d[:, 1], d[:, 2], d[:, 3], d[:, 4].astype(int)), len(rows)


@dataclasses.dataclass(frozen=True)
class FoundSeat:
    """A discovered seat: centre azimuth/elevation and median face width (rad); coverage =
    fraction of sampled frames with its face; `frames` the set of those frames."""

    theta: float
    phi: float
    width: float
    coverage: float
    frames: frozenset


def _compatible(det: Detections, i: int, centre, width: float) -> float:
    """Angle (rad) from detection i to a cluster (centre direction, median width rad), or inf
    when i cannot be that face: farther than LINK_WIDTHS widths or of another size."""
    ratio = det.width[i] / width
    if not SIZE_RATIO[0] <= ratio <= SIZE_RATIO[1]:
        return np.inf
    ang = float(equirect.angle_between(centre, det.dirs[i]))
    return ang if ang <= LINK_WIDTHS * max(det.width[i], width) else np.inf


def _cluster(det: Detections) -> list[np.ndarray]:
    """Greedy clustering by direction and size: detections (strongest first) join the nearest
    compatible cluster (`_compatible`), else start one; then each detection is reassigned to
    its nearest compatible final cluster. Returns index arrays."""
    order = np.argsort(-det.score, kind="stable")
    dirs = det.dirs
    sums, widths = [], []

    def best(i):
        c = [s / np.linalg.norm(s) for s in sums]
        ang = [_compatible(det, i, c[j], float(np.median(widths[j]))) for j in range(len(c))]
        j = int(np.argmin(ang)) if ang else -1
        return j if j >= 0 and np.isfinite(ang[j]) else -1

    for i in order:
        j = best(i)
        if j >= 0:
            sums[j] = sums[j] + dirs[i]
            widths[j].append(det.width[i])
        else:
            sums.append(dirs[i].copy())
            widths.append([det.width[i]])
    owner = np.array([best(i) for i in range(len(dirs))], int)
    return [np.flatnonzero(owner == j) for j in range(len(sums)) if (owner == j).any()]


def _one_per_frame(det: Detections, idx: np.ndarray) -> np.ndarray:
    """A face appears once per frame: keep each frame's strongest detection of the cluster."""
    keep = {}
    for i in idx[np.argsort(-det.score[idx], kind="stable")]:
        keep.setdefault(int(det.frame[i]), i)
    return np.array(sorted(keep.values()), int)


def _summary(det: Detections, idx: np.ndarray, n_frames: int) -> FoundSeat:
    idx = _one_per_frame(det, idx)
    m = det.dirs[idx].sum(0)
    th, ph = equirect.dir_to_angles(m)
    frames = frozenset(int(f) for f in det.frame[idx])
    return FoundSeat(float(th), float(ph), float(np.median(det.width[idx])),
                     len(frames) / n_frames, frames)


def find_seats(det: Detections, n_frames: int, min_fraction: float = 0.3) -> list[FoundSeat]:
    """Seats from detections over `n_frames` sampled frames (the rules in the module doc),
    ordered by azimuth from -180°."""
    groups = _cluster(det)
    while True:
        seats = [_summary(det, g, n_frames) for g in groups]
        merge = None
        for i in range(len(seats)):
            for j in range(i + 1, len(seats)):
                a, b = seats[i], seats[j]
                ang = float(equirect.angle_between(equirect.angles_to_dir(a.theta, a.phi),
                                                   equirect.angles_to_dir(b.theta, b.phi)))
                w = max(a.width, b.width)
                both = len(a.frames & b.frames) / max(1, min(len(a.frames), len(b.frames)))
                if ang < SAME_TRACK_WIDTHS * w and both <= SAME_TRACK_COOCCURRENCE:
                    merge = ("join", i, j)  # (almost) never seen together: one person moving
                elif ang < MIN_FACE_GAP * w:
                    # Seen together but closer than two faces can be: the weaker is not a face.
                    weak = j if (len(a.frames), a.width) >= (len(b.frames), b.width) else i
                    merge = ("drop", weak)
                if merge:
                    break
            if merge:
                break
        if merge is None:
            break
        if merge[0] == "drop":
            groups.pop(merge[1])
        else:
            groups[merge[1]] = np.concatenate([groups[merge[1]], groups.pop(merge[2])])
    need = max(1, math.ceil(min_fraction * n_frames - 1e-9))
    found = [s for s in seats if len(s.frames) >= need]
    return sorted(found, key=lambda s: s.theta)


def discover_seats(frames, detector, min_fraction: float = 0.3, facilitator: int = 0,
                   facilitator_type: str = "unknown") -> tuple[Seats, list[FoundSeat]]:
    """Seats (with face widths) from face detections over sampled equirect frames ->
    (Seats, the FoundSeat list, with coverage). Raises SeatsError when no seat is found."""
    det, n = scan_frames(frames, detector)
    found = find_seats(det, n, min_fraction)
    if not found:
        raise SeatsError(
            f"seat discovery: no face seen in >= {min_fraction:.0%} of {n} sampled frames; "
            "pass a seats JSON file (--seats)")
    if not 0 <= facilitator < len(found):
        raise SeatsError(
            f"facilitator seat {facilitator} not in [0, {len(found)}) discovered seats")
    seats = Seats(tuple(s.theta for s in found), tuple(s.phi for s in found), facilitator,
                  tuple(f"person{i}" for i in range(len(found))), facilitator_type,
                  tuple(s.width for s in found))
    return seats, found


def describe(found: list[FoundSeat]) -> str:
    """One line per discovered seat: index, azimuth, elevation, face width (°), coverage."""
    return "\n".join(
        f"  seat {i}: azimuth {math.degrees(s.theta):7.1f}°, elevation "
        f"{math.degrees(s.phi):5.1f}°, face {math.degrees(s.width):4.1f}° wide, seen in "
        f"{s.coverage:.0%} of sampled frames" for i, s in enumerate(found))


def calibrate_face_widths(seats: Seats, frames, detector, seat_fov: float) -> Seats:
    """Fill unknown face widths (seats file without `face_width_deg`): the median width of the
    faces picked in each seat's wide crop over sampled frames; still None where none is."""
    if seats.face_widths_rad and all(w is not None for w in seats.face_widths_rad):
        return seats
    frames = list(frames)
    h, w = frames[0].shape[:2]
    views = seat_faces.seat_views(seats.azimuths_rad, seats.elevations_rad,
                                  [None] * seats.num, w, seat_fov)
    padded = [equirect.pad_wrap(f) for f in frames]
    widths = []
    for i, v in enumerate(views):
        if seats.face_width(i) is not None:
            widths.append(seats.face_width(i))
            continue
        maps = v.crop_maps(w, h)
        found = []
        for p in padded:
            c = seat_faces.candidates(v, equirect.remap_padded(p, maps), detector)
            pick = seat_faces.SeatTracker(v).pick(c)
            if pick is not None:
                found.append(pick.width)
        widths.append(float(np.median(found)) if found else None)
    return dataclasses.replace(seats, face_widths_rad=tuple(widths))
