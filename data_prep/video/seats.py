"""Seats around the 360° camera: the seats JSON file, read, checked and written.

Seats JSON (angles in degrees, azimuth + to the right of the image centre column):
    {"seats": [{"azimuth_deg": -90, "elevation_deg": 0, "name": "robot", "face_width_deg": 9},
               {"azimuth_deg": 0}, {"azimuth_deg": 90}],
     "facilitator": 0, "facilitator_type": "robot"}
Shorthand: {"azimuths_deg": [-90, 0, 90], "facilitator": 0}. Person id = seat index.
`face_width_deg` (optional) is the expected face width; discovery
(`data_prep.video.seat_discovery`) writes it (and, for the reader's information, `coverage`:
the fraction of sampled frames the face was seen in).

A seats file is held to the rule discovery keeps (`check_separation`): two seats closer than
`MIN_FACE_GAP` face widths (the seat's `face_width_deg`, or, when unknown, the smallest face a
seat crop finds, `seat_faces.smallest_face`: 1.5 x 2.8° = 4.2° at the default 75° crop) are
refused, naming both: their crops would gate the same face (a seat's neighbourhood is at least
0.75 face widths and at most half the way to the next seat) and the other face would be lost.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from data_prep.video import equirect, seat_faces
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
MIN_FACE_GAP = 1.5  # face widths: two people's face centres are never closer


def min_separation(seats: Seats, i: int, j: int, seat_fov: float = DEFAULT_SEAT_FOV) -> float:
    """Smallest angle (rad) seats i and j may be apart: `MIN_FACE_GAP` x the wider of their
    face widths (`seat_faces.smallest_face(seat_fov)` where a width is unknown)."""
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
