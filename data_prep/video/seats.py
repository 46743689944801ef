"""Seats around the 360° camera: JSON config or discovery from face detections.

Seats JSON (angles in degrees, azimuth + to the right of the image centre column):
    {"seats": [{"azimuth_deg": -90, "elevation_deg": 0, "name": "robot"},
               {"azimuth_deg": 0}, {"azimuth_deg": 90}],
     "facilitator": 0, "facilitator_type": "robot"}
Shorthand: {"azimuths_deg": [-90, 0, 90], "facilitator": 0}. Person id = seat index.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile

import numpy as np

from data_prep.video import equirect, faces
from ibc_jax.errors import UserError


class SeatsError(UserError):
    """Seats that cannot be used: a bad seats file or no seat found by discovery."""


@dataclasses.dataclass(frozen=True)
class Seats:
    azimuths_rad: tuple[float, ...]
    elevations_rad: tuple[float, ...]
    facilitator: int = 0
    names: tuple[str, ...] = ()
    facilitator_type: str = "unknown"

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

    @property
    def num(self) -> int:
        return len(self.azimuths_rad)

    def role(self, i: int) -> str:
        return "facilitator" if i == self.facilitator else "participant"

    def to_json_dict(self) -> dict:
        seats = []
        for i in range(self.num):
            s = {"azimuth_deg": math.degrees(self.azimuths_rad[i]),
                 "elevation_deg": math.degrees(self.elevations_rad[i])}
            if self.names:
                s["name"] = self.names[i]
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
        az, el, names = [], [], []
        for i, s in enumerate(items):
            if not isinstance(s, dict) or "azimuth_deg" not in s:
                raise SeatsError(f"{source}: seats[{i}] needs an 'azimuth_deg' field")
            az.append(_num(s["azimuth_deg"], f"{source}: seats[{i}].azimuth_deg"))
            el.append(_num(s.get("elevation_deg", 0.0), f"{source}: seats[{i}].elevation_deg"))
            names.append(str(s.get("name", f"person{i}")))
    elif "azimuths_deg" in d:
        if not isinstance(d["azimuths_deg"], list) or not d["azimuths_deg"]:
            raise SeatsError(f"{source}: 'azimuths_deg' must be a non-empty list")
        az = [_num(a, f"{source}: azimuths_deg[{i}]") for i, a in enumerate(d["azimuths_deg"])]
        el_in = d.get("elevations_deg", [0.0] * len(az))
        if not isinstance(el_in, list) or len(el_in) != len(az):
            raise SeatsError(f"{source}: 'elevations_deg' must list {len(az)} numbers")
        el = [_num(e, f"{source}: elevations_deg[{i}]") for i, e in enumerate(el_in)]
        names = [str(n) for n in d.get("names", [f"person{i}" for i in range(len(az))])]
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
    return Seats(tuple(float(equirect.wrap_angle(math.radians(a))) for a in az),
                 tuple(math.radians(e) for e in el), fac, tuple(names), ftype)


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


def save_seats_json(seats: Seats, path) -> None:
    """Atomic write of a seats JSON file."""
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(seats.to_json_dict(), f, indent=2)
    os.replace(tmp, path)


def detect_faces_360(frame: np.ndarray, detector, fov_rad: float = math.radians(90),
                     num_views: int = 8, elevation_rad: float = 0.0, min_crop: int = 192):
    """Detect faces all around an equirect frame with `num_views` overlapping crops.

    Returns an (N, 3) array of [theta, phi, score] (rad, rad, [0,1]); the same face may be
    listed twice when it lies in two overlapping views.
    """
    h, w = frame.shape[:2]
    if w != 2 * h:
        raise SeatsError(f"equirect frame must have W = 2H, got {w}x{h}")
    size = max(min_crop, equirect.native_crop_width(w, fov_rad))
    padded = equirect.pad_wrap(frame)
    out = []
    for k in range(num_views):
        th0 = float(equirect.wrap_angle(2 * math.pi * k / num_views))
        maps = equirect.crop_maps(w, h, th0, elevation_rad, fov_rad, size, size)
        crop = equirect.remap_padded(padded, maps)
        boxes, scores = detector(crop)
        for b, s in zip(boxes, scores, strict=False):
            th, ph, _ = faces.box_to_angles(b, th0, elevation_rad, fov_rad, size, size)
            out.append((th, ph, s))
    return np.array(out, float).reshape(-1, 3)


def cluster_azimuths(theta, merge_rad: float):
    """Circular 1-D clustering: split sorted azimuths at gaps > merge_rad -> index arrays."""
    theta = np.asarray(theta, float)
    if theta.size == 0:
        return []
    order = np.argsort(theta)
    t = theta[order]
    gaps = np.diff(np.concatenate([t, [t[0] + 2 * math.pi]]))
    big = np.nonzero(gaps > merge_rad)[0]
    if big.size == 0:
        return [order]
    start = (big[-1] + 1) % t.size  # begin after the last big gap (handles the seam)
    rolled = np.roll(order, -start)
    rgaps = np.roll(gaps, -start)
    clusters, cur = [], []
    for idx, g in zip(rolled, rgaps, strict=False):
        cur.append(idx)
        if g > merge_rad:
            clusters.append(np.array(cur))
            cur = []
    if cur:
        clusters.append(np.array(cur))
    return clusters


def discover_seats(frames, detector, min_fraction: float = 0.3,
                   merge_rad: float = math.radians(20), facilitator: int = 0,
                   facilitator_type: str = "unknown") -> Seats:
    """Seats from face detections over sampled equirect frames.

    A seat is a cluster of detection azimuths seen in at least `min_fraction` of the frames.
    Seats are ordered by azimuth (ascending from -180°); centre = circular mean, elevation =
    median. Raises SeatsError when no seat is found.
    """
    dets, frame_ids = [], []
    n_frames = 0
    for i, fr in enumerate(frames):
        d = detect_faces_360(fr, detector)
        dets.append(d)
        frame_ids.append(np.full(len(d), i))
        n_frames += 1
    if n_frames == 0:
        raise SeatsError("discover_seats: no frames")
    d = np.concatenate(dets) if dets else np.zeros((0, 3))
    fid = np.concatenate(frame_ids) if frame_ids else np.zeros(0, int)
    seats = []
    for c in cluster_azimuths(d[:, 0], merge_rad):
        if len(np.unique(fid[c])) < max(1, math.ceil(min_fraction * n_frames)):
            continue
        th = math.atan2(np.sin(d[c, 0]).mean(), np.cos(d[c, 0]).mean())
        seats.append((th, float(np.median(d[c, 1]))))
    if not seats:
        raise SeatsError(
            f"discover_seats: no face seen in >= {min_fraction:.0%} of {n_frames} sampled frames; "
            "pass a seats JSON file (--seats)")
    seats.sort()
    if not 0 <= facilitator < len(seats):
        raise SeatsError(
            f"facilitator seat {facilitator} not in [0, {len(seats)}) discovered seats")
    return Seats(tuple(s[0] for s in seats), tuple(s[1] for s in seats), facilitator,
                 tuple(f"person{i}" for i in range(len(seats))), facilitator_type)
