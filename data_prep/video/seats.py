"""Seats around the 360° camera: JSON config or discovery from face detections.

Seats JSON (angles in degrees, azimuth + to the right of the image centre column):
    {"seats": [{"azimuth_deg": -90, "elevation_deg": 0, "name": "robot", "face_width_deg": 9},
               {"azimuth_deg": 0}, {"azimuth_deg": 90}],
     "facilitator": 0, "facilitator_type": "robot"}
Shorthand: {"azimuths_deg": [-90, 0, 90], "facilitator": 0}. Person id = seat index.
`face_width_deg` (optional) is the expected face width; discovery writes it (and, for the
reader's information, `coverage`: the fraction of sampled frames the face was seen in).

Discovery (`discover_seats`): faces are detected all around sampled frames
(`detect_faces_360`), detections are clustered by direction (azimuth and elevation), a
cluster must be seen in `min_fraction` of the frames; two nearby clusters (within
`SAME_TRACK_WIDTHS` face widths) that are (almost) never seen on the same frame are one person
moving (the same track) and are joined; of two clusters seen together but closer than
`MIN_FACE_GAP` face widths (closer than two faces can be), the weaker is dropped.

A seats file is held to the same rule (`check_separation`): two seats closer than `MIN_FACE_GAP`
face widths (the seat's `face_width_deg`, or, when unknown, the smallest face a seat crop finds,
`seat_faces.smallest_face`: 1.5 x 2.8° = 4.2° at the default 75° crop) are refused, naming
both: their crops would gate the same face (a seat's neighbourhood is at least 0.75 face widths
and at most half the way to the next seat) and the other face would be lost.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from data_prep.video import equirect, faces
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_write


class SeatsError(UserError):
    """Seats that cannot be used: a bad seats file or no seat found by discovery."""


@dataclasses.dataclass(frozen=True)
class Seats:
    azimuths_rad: tuple[float, ...]
    elevations_rad: tuple[float, ...]
    facilitator: int = 0
    names: tuple[str, ...] = ()
    facilitator_type: str = "unknown"
    face_widths_rad: tuple[float | None, ...] = ()  # expected face widths (rad); () = unknown

    def __post_init__(self):
        n = len(self.azimuths_rad)
        if n == 0:
            raise SeatsError("Seats: at least one seat is needed")
        if len(self.elevations_rad) != n:
            raise SeatsError(f"Seats: {n} azimuths but {len(self.elevations_rad)} elevations")
        if not 0 <= self.facilitator < n:
            raise SeatsError(f"Seats: facilitator index {self.facilitator} not in [0, {n})")
        if self.names and len(self.names) != n:
            raise SeatsError(f"Seats: {n} seats but {len(self.names)} names")
        if self.face_widths_rad and len(self.face_widths_rad) != n:
            raise SeatsError(f"Seats: {n} seats but {len(self.face_widths_rad)} face widths")

    def face_width(self, i: int) -> float | None:
        """Expected face width (rad) of seat i, None when unknown."""
        return self.face_widths_rad[i] if self.face_widths_rad else None

    @property
    def num(self) -> int:
        return len(self.azimuths_rad)

    def role(self, i: int) -> str:
        return "facilitator" if i == self.facilitator else "participant"

    def to_json_dict(self, coverage=None) -> dict:
        """The seats JSON object (degrees, rounded to 0.01°); `coverage` (optional, per seat)
        is written for the reader and ignored when read back."""
        seats = []
        for i in range(self.num):
            s = {"azimuth_deg": round(math.degrees(self.azimuths_rad[i]), 2),
                 "elevation_deg": round(math.degrees(self.elevations_rad[i]), 2)}
            if self.face_width(i) is not None:
                s["face_width_deg"] = round(math.degrees(self.face_width(i)), 2)
            if self.names:
                s["name"] = self.names[i]
            if coverage is not None:
                s["coverage"] = round(float(coverage[i]), 3)
            seats.append(s)
        return {"seats": seats, "facilitator": self.facilitator,
                "facilitator_type": self.facilitator_type}


def _num(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SeatsError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def seats_from_dict(d: dict, source: str = "seats") -> Seats:
    """Validate a parsed seats JSON object -> Seats (errors name the source and field)."""
    if not isinstance(d, dict):
        raise SeatsError(f"{source}: top level must be an object, got {type(d).__name__}")
    if "seats" in d:
        items = d["seats"]
        if not isinstance(items, list) or not items:
            raise SeatsError(f"{source}: 'seats' must be a non-empty list")
        az, el, names, fw = [], [], [], []
        for i, s in enumerate(items):
            if not isinstance(s, dict) or "azimuth_deg" not in s:
                raise SeatsError(f"{source}: seats[{i}] needs an 'azimuth_deg' field")
            az.append(_num(s["azimuth_deg"], f"{source}: seats[{i}].azimuth_deg"))
            el.append(_num(s.get("elevation_deg", 0.0), f"{source}: seats[{i}].elevation_deg"))
            names.append(str(s.get("name", f"person{i}")))
            if "face_width_deg" in s:
                w = _num(s["face_width_deg"], f"{source}: seats[{i}].face_width_deg")
                if not 1.0 <= w <= 90.0:
                    raise SeatsError(f"{source}: seats[{i}].face_width_deg must be in [1, 90] "
                                     f"degrees, got {w}")
                fw.append(math.radians(w))
            else:
                fw.append(None)
    elif "azimuths_deg" in d:
        if not isinstance(d["azimuths_deg"], list) or not d["azimuths_deg"]:
            raise SeatsError(f"{source}: 'azimuths_deg' must be a non-empty list")
        az = [_num(a, f"{source}: azimuths_deg[{i}]") for i, a in enumerate(d["azimuths_deg"])]
        el_in = d.get("elevations_deg", [0.0] * len(az))
        if not isinstance(el_in, list) or len(el_in) != len(az):
            raise SeatsError(f"{source}: 'elevations_deg' must list {len(az)} numbers")
        el = [_num(e, f"{source}: elevations_deg[{i}]") for i, e in enumerate(el_in)]
        names = [str(n) for n in d.get("names", [f"person{i}" for i in range(len(az))])]
        fw = [None] * len(az)
    else:
        raise SeatsError(f"{source}: needs a 'seats' list or an 'azimuths_deg' list")
    for i, e in enumerate(el):
        if abs(e) >= 90:
            raise SeatsError(f"{source}: seat {i} elevation {e}° must be in (-90, 90)")
    fac = d.get("facilitator", 0)
    if isinstance(fac, bool) or not isinstance(fac, int) or not 0 <= fac < len(az):
        raise SeatsError(
            f"{source}: 'facilitator' must be a seat index in [0, {len(az)}), got {fac!r}")
    ftype = d.get("facilitator_type", "unknown")
    if not isinstance(ftype, str):
        raise SeatsError(f"{source}: 'facilitator_type' must be a string, got {ftype!r}")
    widths = tuple(fw) if any(w is not None for w in fw) else ()
    seats = Seats(tuple(float(equirect.wrap_angle(math.radians(a))) for a in az),
                  tuple(math.radians(e) for e in el), fac, tuple(names), ftype, widths)
    check_separation(seats, source)
    return seats


DEFAULT_SEAT_FOV = math.radians(75.0)  # the video pipeline's default --seat_fov_deg


def min_separation(seats: Seats, i: int, j: int, seat_fov: float = DEFAULT_SEAT_FOV) -> float:
    """Smallest angle (rad) seats i and j may be apart: `MIN_FACE_GAP` x the wider of their
    face widths (`seat_faces.smallest_face(seat_fov)` where a width is unknown)."""
    from data_prep.video import seat_faces

    widths = [seats.face_width(k) for k in (i, j)]
    floor = seat_faces.smallest_face(seat_fov)
    return MIN_FACE_GAP * max(floor if w is None else w for w in widths)


def check_separation(seats: Seats, source: str, seat_fov: float = DEFAULT_SEAT_FOV) -> None:
    """`SeatsError` naming the first two seats (index, name, azimuth) closer than
    `min_separation`: duplicates (-15° twice, or -15.001° and -15°) would share one face."""
    d = equirect.angles_to_dir(np.asarray(seats.azimuths_rad, float),
                               np.asarray(seats.elevations_rad, float))
    for i in range(seats.num):
        for j in range(i + 1, seats.num):
            gap = float(equirect.angle_between(d[i], d[j]))
            need = min_separation(seats, i, j, seat_fov)
            if gap < need:
                name = lambda k: (f"seat {k}" + (f" ({seats.names[k]})" if seats.names else "")
                                  + f" at azimuth {math.degrees(seats.azimuths_rad[k]):.3f}°")
                raise SeatsError(
                    f"{source}: {name(i)} and {name(j)} are {math.degrees(gap):.3f}° apart, "
                    f"closer than two faces can be ({math.degrees(need):.1f}° = {MIN_FACE_GAP} "
                    "face widths): one face would be found for both and the other lost; "
                    "remove the duplicate seat or correct its azimuth")


def load_seats_json(path) -> Seats:
    try:
        with open(path) as f:
            d = json.load(f)
    except FileNotFoundError:
        raise SeatsError(f"seats file '{path}' not found") from None
    except json.JSONDecodeError as e:
        raise SeatsError(f"seats file '{path}': invalid JSON ({e})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SeatsError(f"seats file '{path}': cannot read it ({e})") from None
    return seats_from_dict(d, source=str(path))


def save_seats_json(seats: Seats, path, coverage=None) -> None:
    """Atomic write of a seats JSON file (the format `load_seats_json` reads)."""
    atomic_write(str(path), lambda f: f.write(json.dumps(seats.to_json_dict(coverage),
                                                         indent=2) + "\n"))


# ------------------------------------------------------------------------------ discovery
SCAN_VIEWS = 8                   # views around the horizon, 45° apart
SCAN_FOV = math.radians(90.0)    # each view's horizontal (and vertical) FOV
MAX_SCAN_PX = 768                # scan views are at most this wide (px); finer is downsampled
MIN_SCAN_FACE_PX = 24            # smallest face box the scan looks for (px)
MIN_FACE_GAP = 1.5               # face widths: two people's face centres are never closer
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
    from data_prep.video import seat_faces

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
