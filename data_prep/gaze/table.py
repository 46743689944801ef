"""The gaze table: every person's gaze, frame by frame, for one recorded (or simulated) session.

In memory a `GazeTable` holds NumPy arrays of shape `[T, P]` (T frames, P people; person index =
seat index). On disk it is a long-format CSV, one row per (frame, person), with the columns

    frame, time_s, person, role, seat_azimuth_rad, yaw, pitch, valid, confidence[, speaking]

optionally followed by the face columns (`FACE_COLUMNS`: where the person's face was found
and how sure the detector was; the video pipeline writes them)

    face_azimuth_rad, face_elevation_rad, face_size_rad, face_score

and a JSON sidecar `<table>.meta.json` with `fps`, `num_people`, `facilitator_type`,
`facilitator_person`, `seat_azimuths_rad`, `source`; any other sidecar keys (e.g. the video
pipeline's `seat_elevations_rad`, `gaze_available`, `coverage`) are kept in `GazeTable.extra`.
`facilitator_type` is the facilitator's label: the simulator's styles (`FACILITATOR_TYPES`) or
a lab's own (`moderator`, `robot`): lower-case letters, digits and underscores starting with a
letter (`check_label`), since it names the TFDS splits `<label>_fold<f>_<train|test>`.

Angles are radians in the L2CS-Net convention, relative to the line from the person's face to the
360° camera at the centre of the group: (0, 0) = looking at the camera, yaw > 0 = toward the
image-left of a camera view centred on the face, pitch > 0 = up. `to_world` maps them to world
azimuth / elevation. Rows with `valid == 0` carry no usable angle (written as `nan`); their
`confidence` may still be > 0 (e.g. a face was detected but no gaze was estimated).

`read_table` checks everything against the format and the sidecar (field types and ranges,
`time_s` = frame / fps within 1 ms, `seat_azimuth_rad` = the sidecar's value within 1e-4 rad,
confidence in [0, 1], valid angles in [-pi, pi], `speaking` 0 or 1); a `GazeTableError` names
the file, line, column and the value expected and found.

The optional last column `speaking` (0/1) says who is talking on each frame (from the
simulator's turns, or a speaker-diarization RTTM file through
`data_prep.gaze.rttm.add_rttm`). A table without it has unknown speech activity
(`GazeTable.speaking is None`); it is all-or-nothing per table.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import os
import re

import numpy as np

from data_prep.gaze.text_files import decode_utf8, read_utf8
from ibc_jax import geometry
from ibc_jax.errors import UserError
from ibc_jax.geometry import gaze_vector_camera  # noqa: F401  (re-exported)
from ibc_jax.io import atomic_write

COLUMNS = (
    "frame", "time_s", "person", "role", "seat_azimuth_rad", "yaw", "pitch", "valid", "confidence",
)
# Optional: face box centre direction and angular width (rad; nan = no face), detector score.
FACE_COLUMNS = ("face_azimuth_rad", "face_elevation_rad", "face_size_rad", "face_score")
META_FIELDS = (
    "fps", "num_people", "facilitator_type", "facilitator_person", "seat_azimuths_rad", "source",
)
SPEAKING_COLUMN = "speaking"  # optional 10th column: 0/1 per (frame, person)
ROLES = ("facilitator", "participant")
# The simulator's facilitator styles (the paper's three types). A table's `facilitator_type` is
# any label (`check_label`): a lab's own ("moderator", "robot") is as good as these.
FACILITATOR_TYPES = ("teacher", "music_teacher", "musician")
# A label names TFDS splits (`<label>_fold<f>_<train|test>`) and run directories: lower-case
# letters, digits and underscores, starting with a letter.
LABEL_PATTERN = re.compile(r"[a-z][a-z0-9_]{0,63}")


class GazeTableError(UserError):
    """A gaze table (or its sidecar) that does not follow the format; names file, line, field."""


def label_problem(label) -> str | None:
    """Why `label` cannot be a facilitator label (None if it can): it must be a string of
    lower-case letters, digits and underscores starting with a letter, at most 64 long."""
    if not isinstance(label, str):
        return f"must be a string, got {label!r}"
    if not LABEL_PATTERN.fullmatch(label):
        return (f"must be lower-case letters, digits and underscores, starting with a letter "
                f"(at most 64; it names the TFDS splits '<label>_fold<f>_<train|test>'), got "
                f"{label!r}")
    return None


def check_label(label, where: str, field: str = "facilitator_type") -> str:
    """`label` if it is a sane facilitator label (`label_problem`), else `GazeTableError`
    naming `where` and `field`."""
    problem = label_problem(label)
    if problem:
        raise GazeTableError(f"{where}: {field} {problem}")
    return label


@dataclasses.dataclass
class GazeTable:
    """One session. Arrays are `[T, P]`; `yaw`, `pitch` in radians, `valid` bool,
    `confidence` in [0, 1]; `seat_azimuths_rad [P]` world azimuth of each seat (+ = right);
    `speaking [T, P]` bool (who talks on each frame) or None (unknown)."""

    yaw: np.ndarray
    pitch: np.ndarray
    valid: np.ndarray
    confidence: np.ndarray
    fps: float
    facilitator_person: int
    facilitator_type: str
    seat_azimuths_rad: np.ndarray
    source: str = "unknown"
    name: str = "session"
    extra: dict = dataclasses.field(default_factory=dict)  # further sidecar keys (JSON values)
    # Optional face columns: `face_box [T, P, 3]` (azimuth, elevation, width; rad, nan where no
    # face was found) and `face_score [T, P]` in [0, 1] (0 where none). Both or neither.
    face_box: np.ndarray | None = None
    face_score: np.ndarray | None = None
    speaking: np.ndarray | None = None  # [T, P] bool; None = speech activity unknown

    @property
    def num_frames(self) -> int:
        return int(self.yaw.shape[0])

    @property
    def num_people(self) -> int:
        return int(self.yaw.shape[1])

    @property
    def participants(self) -> list[int]:
        return [p for p in range(self.num_people) if p != self.facilitator_person]

    def meta(self) -> dict:
        """The sidecar: `extra` first, then the format's own fields (which win on a clash)."""
        return {
            **self.extra,
            "fps": float(self.fps),
            "num_people": self.num_people,
            "facilitator_type": self.facilitator_type,
            "facilitator_person": int(self.facilitator_person),
            "seat_azimuths_rad": [float(a) for a in self.seat_azimuths_rad],
            "source": self.source,
        }

    def validate(self, where: str = "gaze table") -> GazeTable:
        """Raises `GazeTableError` naming the offending field; returns self."""
        shape = self.yaw.shape
        if len(shape) != 2 or shape[0] < 1 or shape[1] < 2:
            raise GazeTableError(f"{where}: yaw must be [T >= 1, P >= 2], got shape {shape}")
        for field in ("pitch", "valid", "confidence") + (
                ("speaking",) if self.speaking is not None else ()):
            if np.shape(getattr(self, field)) != shape:
                raise GazeTableError(
                    f"{where}: {field} has shape {np.shape(getattr(self, field))}, yaw has {shape}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise GazeTableError(f"{where}: fps must be positive, got {self.fps}")
        check_label(self.facilitator_type, where)
        if not 0 <= self.facilitator_person < shape[1]:
            raise GazeTableError(f"{where}: facilitator_person {self.facilitator_person} is not a "
                                 f"person index in [0, {shape[1]})")
        if np.shape(self.seat_azimuths_rad) != (shape[1],):
            raise GazeTableError(f"{where}: seat_azimuths_rad needs {shape[1]} values, got "
                                 f"{np.shape(self.seat_azimuths_rad)}")
        valid = self.valid.astype(bool)
        for field in ("yaw", "pitch"):
            values = getattr(self, field)
            bad = valid & ~np.isfinite(values)
            if bad.any():
                t, p = np.argwhere(bad)[0]
                raise GazeTableError(f"{where}: {field} is not finite on a valid row "
                                     f"(frame {t}, person {p})")
            if (np.abs(values[valid]) > np.pi + 1e-6).any():
                t, p = np.argwhere(valid & (np.abs(np.nan_to_num(values)) > np.pi + 1e-6))[0]
                raise GazeTableError(f"{where}: {field} = {values[t, p]} rad outside [-pi, pi] "
                                     f"(frame {t}, person {p}; degrees? the table holds "
                                     f"radians)")
        c = self.confidence
        if (~np.isfinite(c) | (c < 0) | (c > 1)).any():
            t, p = np.argwhere(~np.isfinite(c) | (c < 0) | (c > 1))[0]
            raise GazeTableError(f"{where}: confidence = {c[t, p]} outside [0, 1] "
                                 f"(frame {t}, person {p})")
        if (self.face_box is None) != (self.face_score is None):
            raise GazeTableError(f"{where}: face_box and face_score go together")
        if self.face_box is not None:
            _check_faces(where, self.face_box, self.face_score, shape)
        if self.speaking is not None:
            s = np.asarray(self.speaking)
            bad = ~np.isin(s, (0, 1))
            if bad.any():
                t, p = np.argwhere(bad)[0]
                raise GazeTableError(f"{where}: speaking = {s[t, p].item()!r} is not 0 or 1 "
                                     f"(frame {t}, person {p})")
            self.speaking = s.astype(bool)
        return self

    def with_speaking(self, speaking: np.ndarray | None) -> GazeTable:
        """A copy with speech activity `speaking [T, P]` (0/1 or bool; None = unknown)."""
        return dataclasses.replace(self, speaking=None if speaking is None
                                   else np.asarray(speaking)).validate(self.name)


def _check_faces(where: str, box: np.ndarray, score: np.ndarray, shape, locate=None) -> None:
    """Face columns: shapes [T, P, 3] / [T, P]; a face row has a finite azimuth in [-pi, pi],
    elevation in [-pi/2, pi/2], width in (0, pi]; a no-face row is nan in all three; score in
    [0, 1]. `locate(t, p)` names a row in the message (default: frame and person)."""
    locate = locate or (lambda t, p: f"frame {t}, person {p}")
    if np.shape(box) != (*shape, 3) or np.shape(score) != shape:
        raise GazeTableError(f"{where}: face_box must be {(*shape, 3)} and face_score {shape}, "
                             f"got {np.shape(box)} and {np.shape(score)}")
    found = np.isfinite(box[..., 0])
    limits = (("face_azimuth_rad", -np.pi, np.pi), ("face_elevation_rad", -np.pi / 2, np.pi / 2),
              ("face_size_rad", 0.0, np.pi))
    for k, (name, lo, hi) in enumerate(limits):
        v = box[..., k]
        bad = found & ~((v >= lo - 1e-6) & (v <= hi + 1e-6) & ((v > 0) if k == 2 else True))
        bad |= ~found & ~np.isnan(v)
        if bad.any():
            t, p = np.argwhere(bad)[0]
            raise GazeTableError(f"{where}: {name} = {v[t, p]} ({locate(t, p)}): must be "
                                 f"in [{lo:.4f}, {hi:.4f}] where a face was found and nan, "
                                 f"like face_azimuth_rad, where none was")
    bad = ~((score >= 0) & (score <= 1))
    if bad.any():
        t, p = np.argwhere(bad)[0]
        raise GazeTableError(f"{where}: face_score = {score[t, p]} outside [0, 1] "
                             f"({locate(t, p)})")


def meta_path(path: str) -> str:
    return (path[:-4] if path.endswith(".csv") else path) + ".meta.json"


def write_table(table: GazeTable, path: str) -> None:
    """Writes `path` (CSV) and its sidecar, each atomically (tmp file + rename)."""
    table.validate(path)
    t, p = table.yaw.shape
    frames = np.repeat(np.arange(t), p)
    persons = np.tile(np.arange(p), t)
    valid = table.valid.astype(bool).reshape(-1)
    yaw = np.where(valid, table.yaw.reshape(-1), np.nan)
    pitch = np.where(valid, table.pitch.reshape(-1), np.nan)
    roles = np.where(persons == table.facilitator_person, "facilitator", "participant")
    az = np.asarray(table.seat_azimuths_rad)[persons]
    faces = table.face_box is not None
    with_speaking = table.speaking is not None
    header = COLUMNS + (FACE_COLUMNS if faces else ()) + ((SPEAKING_COLUMN,) if with_speaking else ())
    face_tails = ([f",{b[0]:.6f},{b[1]:.6f},{b[2]:.6f},{s:.4f}" for b, s in zip(
        table.face_box.reshape(-1, 3), table.face_score.reshape(-1), strict=True)]
                  if faces else [""] * len(frames))
    speaking_tails = ([f",{int(v)}" for v in table.speaking.reshape(-1)] if with_speaking
                      else [""] * len(frames))

    def write_csv(f):
        f.write(",".join(header) + "\n")
        lines = [
            f"{fr},{fr / table.fps:.6f},{pe},{ro},{a:.6f},{y:.6f},{pi:.6f},{int(v)},{c:.4f}{ft}{st}\n"
            for fr, pe, ro, a, y, pi, v, c, ft, st in zip(
                frames, persons, roles, az, yaw, pitch, valid, table.confidence.reshape(-1),
                face_tails, speaking_tails, strict=True)
        ]
        f.writelines(lines)

    atomic_write(path, write_csv)
    atomic_write(meta_path(path), lambda f: json.dump(table.meta(), f, indent=2, allow_nan=False))


TIME_TOL_S = 1e-3     # |time_s - frame / fps| allowed (the writer rounds to 1e-6 s)
SEAT_TOL_RAD = 1e-4   # |seat_azimuth_rad - sidecar| allowed, modulo 2 pi (written to 1e-6)


def _is_number(x) -> bool:
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:  # an int too large for a float
        return False


def _is_int(x) -> bool:
    return _is_number(x) and float(x) == int(x)


def _check_meta(mpath: str, meta: dict) -> None:
    """Types and ranges of the format's sidecar fields; errors name the file and the field."""
    def bad(field, want):
        raise GazeTableError(f"{mpath}: field {field!r} must be {want}, got {meta[field]!r}")

    if not (_is_number(meta["fps"]) and meta["fps"] > 0):
        bad("fps", "a positive number")
    if not (_is_int(meta["num_people"]) and meta["num_people"] >= 2):
        bad("num_people", "an integer >= 2")
    p = int(meta["num_people"])
    if not (_is_int(meta["facilitator_person"]) and 0 <= meta["facilitator_person"] < p):
        bad("facilitator_person", f"a person index in [0, {p})")
    problem = label_problem(meta["facilitator_type"])
    if problem:
        raise GazeTableError(f"{mpath}: field 'facilitator_type' {problem}")
    az = meta["seat_azimuths_rad"]
    if not isinstance(az, list) or len(az) != p:
        n = len(az) if isinstance(az, list) else type(az).__name__
        raise GazeTableError(f"{mpath}: field 'seat_azimuths_rad' must be a list of {p} numbers "
                             f"(num_people), got {n}: {az!r}")
    for i, a in enumerate(az):
        if not _is_number(a):
            raise GazeTableError(f"{mpath}: field 'seat_azimuths_rad' item {i} must be a finite "
                                 f"number, got {a!r}")
    if not isinstance(meta["source"], str):
        bad("source", "a string")


def read_meta(path: str) -> dict:
    """The sidecar of table `path`, with the format's fields checked (types and ranges)."""
    mpath = meta_path(path)
    if not os.path.exists(mpath):
        raise GazeTableError(f"{mpath}: metadata sidecar of {path} is missing")
    text = read_utf8(mpath, GazeTableError)
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise GazeTableError(
            f"{mpath}: line {e.lineno}, column {e.colno}: invalid JSON ({e.msg})") from None
    if not isinstance(meta, dict):
        raise GazeTableError(f"{mpath}: expected a JSON object with fields {list(META_FIELDS)}, "
                             f"got {type(meta).__name__}")
    missing = [k for k in META_FIELDS if k not in meta]
    if missing:
        raise GazeTableError(f"{mpath}: missing field(s) {missing}")
    _check_meta(mpath, meta)
    return meta


# Reading streams the file: a first pass counts its lines, then blocks of `BLOCK_ROWS` lines are
# parsed (NumPy's C parser; the csv module for a block it refuses, to name the line and column)
# and checked into arrays allocated once, so memory stays a small multiple of the final arrays.
BLOCK_ROWS = 1 << 16
MAX_TABLE_BYTES = 2 << 30  # the final arrays of one table (2 GiB: ~80 M rows without faces)
_ROLE_CODES = {"participant": 0.0, "facilitator": 1.0}
_INTEGERS = ("frame", "person", "valid", SPEAKING_COLUMN)


def _role_code(text: str) -> float:
    return _ROLE_CODES.get(text.strip(), np.nan)


def table_bytes(rows: int, faces: bool, speaking: bool) -> int:
    """Bytes of the arrays `read_table` returns for `rows` rows: yaw, pitch, confidence
    (float64), valid (bool), the face columns (4 x float64) and speaking (bool) when present."""
    return rows * (3 * 8 + 1 + (4 * 8 if faces else 0) + (1 if speaking else 0))


def _count_lines(f) -> int:
    """Lines from the current position of binary file `f` to its end (a last line without a
    newline counts)."""
    n, last = 0, b"\n"
    for block in iter(lambda: f.read(1 << 24), b""):
        n += block.count(b"\n")
        last = block[-1:]
    return n + (last != b"\n")


class _Block:
    """Lines `first + 2 ...` of a table of `people` persons (`raw`: bytes, newline kept; file
    offset `offset`), parsed: `values [n, C]` float (role as 1 = facilitator, 0 = participant,
    nan = neither)."""

    def __init__(self, path: str, raw: list[bytes], first: int, offset: int, names: tuple,
                 people: int):
        self.path, self.raw, self.first, self.names, self.people = path, raw, first, names, people
        joined = b"".join(raw)
        try:
            text = joined.decode("utf-8")
        except UnicodeDecodeError as e:
            line = first + 2 + joined[: e.start].count(b"\n")
            raise GazeTableError(f"{path}: line {line}: not UTF-8 text (byte "
                                 f"{joined[e.start:e.start + 1]!r} at offset "
                                 f"{offset + e.start})") from None
        self.values = None
        try:
            values = np.loadtxt(io.StringIO(text), delimiter=",", comments=None, quotechar='"',
                                dtype=float, ndmin=2,
                                converters={names.index("role"): _role_code})
            if values.shape == (len(raw), len(names)):  # blank lines are skipped: not here
                self.values = values
        except ValueError:
            pass
        if self.values is None:
            self.values = self._parse_slowly()

    def cells(self, k: int) -> list[str]:
        """The cells of the block's line `k`, as the csv module reads them."""
        line = self.raw[k].decode("utf-8").rstrip("\n").rstrip("\r")
        return next(csv.reader([line]), [])

    def fail(self, k: int, col: str, what: str):
        raise GazeTableError(f"{self.path}: line {self.first + k + 2}, column {col!r}: {what}")

    def _parse_slowly(self) -> np.ndarray:
        """The csv module and `float`, cell by cell: names the first bad line and column."""
        values = np.empty((len(self.raw), len(self.names)))
        for k in range(len(self.raw)):
            cells = self.cells(k)
            line = self.first + k + 2
            if not cells or (len(cells) == 1 and not cells[0].strip()):
                row = self.first + k
                raise GazeTableError(
                    f"{self.path}: line {line}: blank line where frame {row // self.people}, "
                    f"person {row % self.people} was expected (one row per line, sorted by "
                    "frame then person)")
            if len(cells) != len(self.names):
                raise GazeTableError(f"{self.path}: line {line}: expected {len(self.names)} "
                                     f"columns, got {len(cells)}")
            for j, (col, text) in enumerate(zip(self.names, cells, strict=True)):
                if col == "role":
                    values[k, j] = _role_code(text)
                    continue
                try:
                    values[k, j] = float(text)
                except ValueError:
                    self.fail(k, col, f"cannot parse {text!r} as a number")
        return values

    def col(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]

    def cell(self, k: int, name: str) -> str:
        return self.cells(k)[self.names.index(name)]


def _check_block(b: _Block, meta: dict) -> None:
    """Every per-row rule of the format on one block (messages name file, line and column)."""
    p, fps = int(meta["num_people"]), float(meta["fps"])
    for col in _INTEGERS:
        if col in b.names:
            v = b.col(col)
            bad = v != np.round(v)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                b.fail(k, col, f"{b.cell(k, col)!r} is not an integer")
    rows = b.first + np.arange(len(b.raw))
    expect_frame, expect_person = rows // p, rows % p
    bad = (b.col("frame") != expect_frame) | (b.col("person") != expect_person)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise GazeTableError(f"{b.path}: line {b.first + k + 2}: expected frame "
                             f"{expect_frame[k]}, person {expect_person[k]} (rows sorted by "
                             f"frame then person), got {b.cell(k, 'frame')}, "
                             f"{b.cell(k, 'person')}")
    expect_time = expect_frame / fps
    bad = ~(np.abs(b.col("time_s") - expect_time) <= TIME_TOL_S)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        b.fail(k, "time_s", f"expected {expect_time[k]:.6f} (frame {expect_frame[k]} / fps "
                            f"{fps}), found {b.cell(k, 'time_s')!r}")
    expect_az = np.asarray(meta["seat_azimuths_rad"], float)[expect_person]
    diff = np.angle(np.exp(1j * (b.col("seat_azimuth_rad") - expect_az)))
    bad = ~(np.abs(diff) <= SEAT_TOL_RAD)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        b.fail(k, "seat_azimuth_rad", f"expected {expect_az[k]:.6f} (the sidecar's "
                                      f"seat_azimuths_rad[{expect_person[k]}]), found "
                                      f"{b.cell(k, 'seat_azimuth_rad')!r}")
    facilitator = expect_person == int(meta["facilitator_person"])
    bad = b.col("role") != facilitator
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        b.fail(k, "role", f"{b.cell(k, 'role').strip()!r}, expected "
                          f"{ROLES[0] if facilitator[k] else ROLES[1]!r}")
    bad = ~np.isin(b.col("valid"), (0, 1))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        b.fail(k, "valid", f"must be 0 or 1, got {b.cell(k, 'valid')!r}")
    valid = b.col("valid") == 1
    for col in ("yaw", "pitch"):
        v = b.col(col)
        bad = valid & ~(np.abs(v) <= np.pi + 1e-6)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            b.fail(k, col, f"{b.cell(k, col)} on a valid row is not finite or outside [-pi, pi]")
        bad = ~valid & ~np.isnan(v)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            b.fail(k, col, f"{b.cell(k, col)!r} on a row with valid = 0: must be nan (such a "
                           "row has no usable angle; set valid to 1 if it has one)")
    c = b.col("confidence")
    bad = ~((c >= 0) & (c <= 1))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        b.fail(k, "confidence", f"{b.cell(k, 'confidence')!r} outside [0, 1]")
    if SPEAKING_COLUMN in b.names:
        bad = ~np.isin(b.col(SPEAKING_COLUMN), (0, 1))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            b.fail(k, SPEAKING_COLUMN, f"must be 0 or 1, got {b.cell(k, SPEAKING_COLUMN)!r}")


def read_table(path: str, max_bytes: int = MAX_TABLE_BYTES) -> GazeTable:
    """Reads and validates a table; errors name the file, line and column.

    Streams the file (`BLOCK_ROWS` lines at a time into arrays allocated once); a table whose
    arrays would take more than `max_bytes` (`table_bytes`) is refused before any is
    allocated."""
    meta = read_meta(path)
    num_people = int(meta["num_people"])
    fps = float(meta["fps"])
    try:
        f = open(path, "rb")
    except OSError as e:
        raise GazeTableError(f"{path}: cannot open ({e.strerror})") from None
    with f:
        head = f.readline()
        text = decode_utf8(path, head, GazeTableError)
        header = next(csv.reader([text.rstrip("\n").rstrip("\r")]), None) if head else None
        names = None if header is None else tuple(h.strip() for h in header)
        allowed = [COLUMNS + faces + speaking for faces in ((), FACE_COLUMNS)
                   for speaking in ((), (SPEAKING_COLUMN,))]
        if names not in allowed:
            raise GazeTableError(
                f"{path}: line 1: header must be {','.join(COLUMNS)} (optionally followed by "
                f"{','.join(FACE_COLUMNS)}, then optionally {SPEAKING_COLUMN}), got {header}")
        with_faces, with_speaking = FACE_COLUMNS[0] in names, SPEAKING_COLUMN in names
        n = _count_lines(f)
        if n == 0:
            raise GazeTableError(f"{path}: no data rows after the header")
        need = table_bytes(n, with_faces, with_speaking)
        if need > max_bytes:
            raise GazeTableError(
                f"{path}: {n:,} rows would take {need / 2**30:.2f} GiB in memory, above the "
                f"limit of {max_bytes / 2**30:.2f} GiB (read_table's max_bytes, "
                "data_prep.gaze.table.MAX_TABLE_BYTES): split the session into shorter tables")
        out = {k: np.empty(n) for k in ("yaw", "pitch", "confidence")}
        out["valid"] = np.empty(n, bool)
        box = np.empty((n, 4)) if with_faces else None
        speaking = np.empty(n, bool) if with_speaking else None
        f.seek(len(head))
        row, offset = 0, len(head)
        while row < n:
            raw = list(itertools.islice(f, BLOCK_ROWS))
            if not raw:  # the file shrank between the passes
                raise GazeTableError(f"{path}: changed while being read")
            block = _Block(path, raw, row, offset, names, num_people)
            _check_block(block, meta)
            sl = slice(row, row + len(raw))
            for k in ("yaw", "pitch", "confidence"):
                out[k][sl] = block.col(k)
            out["valid"][sl] = block.col("valid") == 1
            if box is not None:
                box[sl] = np.stack([block.col(k) for k in FACE_COLUMNS], -1)
            if speaking is not None:
                speaking[sl] = block.col(SPEAKING_COLUMN) == 1
            row += len(raw)
            offset += sum(len(r) for r in raw)
    if n % num_people:
        raise GazeTableError(
            f"{path}: line {n + 1}: the table ends after frame {(n - 1) // num_people}, person "
            f"{(n - 1) % num_people}; every frame needs a row per person (num_people "
            f"{num_people}): rows are missing")
    t = n // num_people
    shape = (t, num_people)
    face_box = face_score = None
    if box is not None:
        face_box, face_score = box[:, :3].reshape(t, num_people, 3), box[:, 3].reshape(shape)
        _check_faces(path, face_box, face_score, shape,
                     lambda fr, p: f"line {fr * num_people + p + 2}")
    name = os.path.basename(path)
    table = GazeTable(
        yaw=out["yaw"].reshape(shape), pitch=out["pitch"].reshape(shape),
        valid=out["valid"].reshape(shape), confidence=out["confidence"].reshape(shape), fps=fps,
        facilitator_person=int(meta["facilitator_person"]),
        facilitator_type=meta["facilitator_type"],
        seat_azimuths_rad=np.asarray(meta["seat_azimuths_rad"], float), source=meta["source"],
        name=name[:-4] if name.endswith(".csv") else name,
        extra={k: v for k, v in meta.items() if k not in META_FIELDS},
        face_box=face_box, face_score=face_score,
        speaking=None if speaking is None else speaking.reshape(shape),
    )
    return table.validate(path)


def to_world(yaw, pitch, face_azimuth, face_elevation=0.0):
    """Camera-relative gaze of a face seen at (azimuth, elevation) → world (azimuth, elevation).

    World: x right, y up, z toward the image-centre column. All angles in radians, broadcastable
    (`ibc_jax.geometry.camera_gaze_to_world`).
    """
    return geometry.dir_to_angles(
        geometry.camera_gaze_to_world(yaw, pitch, face_azimuth, face_elevation))


def from_world(azimuth, elevation, face_azimuth, face_elevation=0.0):
    """Inverse of `to_world`: world gaze direction → camera-relative (yaw, pitch)."""
    return geometry.world_to_camera_gaze(geometry.angles_to_dir(azimuth, elevation),
                                         face_azimuth, face_elevation)


def face_directions(table: GazeTable) -> tuple[np.ndarray, np.ndarray]:
    """`(azimuth [T, P], elevation [T, P])` (rad, world): where each person's face is seen from
    the camera on each frame — the table's face columns where a face was found; elsewhere (no
    face on that frame, or a table without face columns) the seat's azimuth and the person's
    median face elevation over the table — or, without any face, the sidecar's
    `seat_elevations_rad` (faces above a table-top camera), else 0."""
    t, p = table.num_frames, table.num_people
    az = np.broadcast_to(np.asarray(table.seat_azimuths_rad, float), (t, p)).copy()
    seat_el = table.extra.get("seat_elevations_rad")
    seat_el = (np.asarray(seat_el, float) if seat_el is not None and np.shape(seat_el) == (p,)
               else np.zeros(p))
    el = np.broadcast_to(seat_el, (t, p)).copy()
    if table.face_box is not None:
        found = np.isfinite(table.face_box[..., 0])
        az = np.where(found, table.face_box[..., 0], az)
        with np.errstate(all="ignore"):
            median = np.where(found.any(0), np.nanmedian(
                np.where(found, table.face_box[..., 1], np.nan), axis=0), seat_el)
        el = np.where(found, table.face_box[..., 1], median[None])
    return az, el
