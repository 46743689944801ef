"""Importers from gaze-estimator outputs to the gaze table (data_prep/gaze/table.py).

* `import_l2cs(path, ...)`: L2CS-Net-style rows, one per detected face and frame:
  `frame, face_id, x_min, y_min, x_max, y_max, pitch, yaw[, confidence]` (face box in pixels,
  angles in radians, or degrees with `degrees=True`). `face_to_person` maps each `face_id` (a
  track id) to a person / seat. Columns are read by name: `pitch` is the pitch (beware the
  authors' demo, which unpacks the model's (yaw, pitch) outputs in swapped order — fix that
  upstream, not here). Angles are taken as they come: L2CS convention, camera-relative.
* `import_openface(paths, ...)`: OpenFace 2 CSVs, one file per person (`paths`: {path: person}),
  columns `frame` (1-based), `confidence`, `success`, `gaze_angle_x`, `gaze_angle_y`, `pose_Rx`,
  `pose_Ry` (header cells may carry leading spaces, as OpenFace writes them). `use="gaze"` takes
  the eye-gaze angles, `use="head"` the head pose; converted to the table convention by
  yaw = sign_yaw · x, pitch = sign_pitch · y (default -1, -1: OpenFace's y grows downward and
  its x grows toward the person's left, i.e. image right). Without `gaze_angle_x/y` the angles
  are derived from the per-eye vectors `gaze_{0,1}_{x,y,z}` as OpenFace's GazeAnalyser does:
  g = (g0 + g1) / 2, x = atan2(g.x, -g.z), y = atan2(g.y, -g.z). A file with a `face_id`
  column holding several faces needs `face_id=` (one id, or {path: id}) to pick one.

Frames with no row for a person are invalid. A file with no data row needs `num_frames`. A
frame index far beyond the file's rows (> 10 × distinct frames + 300, a likely typo) is
refused unless `num_frames` gives the session length. A malformed file (not UTF-8, missing
columns, ragged rows, unparsable or non-finite numbers, duplicate frames, confidence outside
[0, 1], unknown face ids) raises `EstimatorFileError` naming the file, line and column.
"""

from __future__ import annotations

import csv
import dataclasses
import io

import numpy as np

from data_prep.gaze.table import GazeTable
from data_prep.gaze.text_files import read_utf8
from ibc_jax.errors import UserError

GAZE_VECTORS = tuple(f"gaze_{eye}_{axis}" for eye in (0, 1) for axis in "xyz")
GAP_FACTOR, GAP_SLACK = 10, 300  # max frame allowed without num_frames: 10 × distinct + 300


class EstimatorFileError(UserError):
    """A malformed estimator file; the message names file, line and column."""


@dataclasses.dataclass
class _Columns:
    values: dict[str, np.ndarray]  # float columns by name
    text: dict[str, list[str]]     # the cells as written (for messages)
    line: np.ndarray               # physical line of each row
    index: dict[str, int]          # 0-based column of each name

    def where(self, col: str, i: int) -> str:
        return f"line {self.line[i]}, column {col!r} (column {self.index[col] + 1})"


def _read_columns(path: str, required: tuple, optional: tuple = (),
                  any_of: tuple = (), hint=None) -> _Columns:
    """Numeric columns of a CSV by (stripped) header name; errors name file, line, column.

    `any_of`: groups of columns of which at least one must be complete (all are read).
    `hint(names) -> str`: appended to a missing-column error (e.g. which option reads the
    columns the file does have)."""
    reader = csv.reader(io.StringIO(read_utf8(path, EstimatorFileError), newline=""))
    header = next(reader, None)
    if header is None:
        raise EstimatorFileError(f"{path}: line 1: empty file, expected a header")
    names = [h.strip() for h in header]
    missing = [c for c in required if c not in names]
    groups = [[c for c in g if c not in names] for g in any_of]
    if missing or (groups and all(groups)):
        what = [repr(missing)] if missing else []
        if groups and all(groups):
            what.append(" or ".join(repr(g) for g in groups))
        extra = hint(names) if hint else ""
        raise EstimatorFileError(f"{path}: line 1: missing column(s) {' and '.join(what)} (the "
                                 f"header has {len(names)} columns){extra}")
    wanted = [c for c in dict.fromkeys(required + optional + sum(any_of, ())) if c in names]
    idx = {c: names.index(c) for c in wanted}
    out = {c: [] for c in wanted}
    lines = []
    for row in reader:
        line = reader.line_num
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(names):
            raise EstimatorFileError(f"{path}: line {line}: {len(row)} cells, header has "
                                     f"{len(names)}")
        for c in wanted:
            out[c].append(row[idx[c]].strip())
        lines.append(line)
    cols = _Columns({}, out, np.asarray(lines, int), idx)
    for c in wanted:
        try:
            values = np.asarray(out[c], float)
        except ValueError:
            values = None
        bad = None if values is None else ~np.isfinite(values)
        if values is None or bad.any():
            for i, text in enumerate(out[c]):
                try:
                    value = float(text)
                except ValueError:
                    raise EstimatorFileError(f"{path}: {cols.where(c, i)}: cannot parse "
                                             f"{text!r} as a number") from None
                if not np.isfinite(value):
                    raise EstimatorFileError(f"{path}: {cols.where(c, i)}: value {text!r} is "
                                             f"not finite")
        cols.values[c] = values
    return cols


def _check_num_frames(num_frames):
    if num_frames is None:
        return None
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) \
            or num_frames < 1:
        raise UserError(f"num_frames must be a positive integer, got {num_frames!r}")
    return int(num_frames)


def _frame_index(path: str, cols: _Columns, base: int) -> np.ndarray:
    """0-based frame indices (float, checked to be whole and >= 0)."""
    idx = cols.values["frame"] - base
    bad = (idx < 0) | (idx != np.round(idx))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EstimatorFileError(f"{path}: {cols.where('frame', i)}: {cols.text['frame'][i]} is "
                                 f"not a frame index ({base}-based)")
    return idx


def _num_frames(files, num_frames: int | None) -> int:
    """Session length: `num_frames`, else the last frame + 1 when the frames are not far beyond
    the rows. `files`: [(path, cols, idx)]; errors name file, line and value."""
    nonempty = [f for f in files if len(f[2])]
    if not nonempty and num_frames is None:
        raise EstimatorFileError(f"{', '.join(f[0] for f in files)}: no data rows after the "
                                 f"header; pass num_frames= to import a session with no "
                                 f"detections")
    if num_frames is None:
        distinct = len(np.unique(np.concatenate([f[2] for f in nonempty])))
        limit = GAP_FACTOR * distinct + GAP_SLACK
        for path, cols, idx in nonempty:
            i = int(np.argmax(idx))
            if idx[i] >= limit:
                raise EstimatorFileError(
                    f"{path}: {cols.where('frame', i)}: {cols.text['frame'][i]} is far beyond "
                    f"the {distinct} distinct frames of the file(s) (more than {GAP_FACTOR} × "
                    f"{distinct} + {GAP_SLACK}; a typo?); pass num_frames= if the session is "
                    f"that long")
        return int(max(f[2].max() for f in nonempty)) + 1
    for path, cols, idx in nonempty:
        i = int(np.argmax(idx))
        if idx[i] >= num_frames:
            raise EstimatorFileError(f"{path}: {cols.where('frame', i)}: {cols.text['frame'][i]} "
                                     f"is beyond num_frames {num_frames}")
    return num_frames


def _check_confidence(path: str, cols: _Columns) -> None:
    if "confidence" not in cols.values:
        return
    c = cols.values["confidence"]
    bad = (c < 0) | (c > 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EstimatorFileError(f"{path}: {cols.where('confidence', i)}: "
                                 f"{cols.text['confidence'][i]} is outside [0, 1]")


def _check_unique(path: str, cols: _Columns, key: np.ndarray, what) -> None:
    """Raises on the second row with the same `key`; `what(k)` describes a key."""
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    if len(same):
        # the duplicate that comes first in the file
        second = min(int(order[j + 1]) for j in same)
        first = int(np.flatnonzero(key == key[second])[0])
        raise EstimatorFileError(f"{path}: {cols.where('frame', second)}: second row for "
                                 f"{what(key[second])} (first on line {cols.line[first]})")


def _table(yaw, pitch, valid, conf, fps, seat_azimuths, facilitator_person, facilitator_type,
           source, name):
    try:
        fps = float(fps)
        seat_azimuths = np.asarray(seat_azimuths, float)
        facilitator_person = int(facilitator_person)
    except (TypeError, ValueError) as e:
        raise UserError(f"{name}: fps, seat_azimuths and facilitator_person must be numbers "
                        f"({e})") from None
    table = GazeTable(
        yaw=np.where(valid, yaw, np.nan), pitch=np.where(valid, pitch, np.nan), valid=valid,
        confidence=np.where(valid, conf, 0.0), fps=fps,
        facilitator_person=facilitator_person, facilitator_type=facilitator_type,
        seat_azimuths_rad=seat_azimuths, source=source, name=name)
    return table.validate(name)


def import_l2cs(path: str, face_to_person: dict, seat_azimuths, facilitator_person: int,
                facilitator_type: str, fps: float = 30.0, num_frames: int | None = None,
                degrees: bool = False, name: str = "session") -> GazeTable:
    """L2CS-Net rows → `GazeTable` with `len(seat_azimuths)` people."""
    num_frames = _check_num_frames(num_frames)
    cols = _read_columns(path, ("frame", "face_id", "x_min", "y_min", "x_max", "y_max",
                                "pitch", "yaw"), ("confidence",))
    v = cols.values
    frames = _frame_index(path, cols, 0)
    p = len(seat_azimuths)
    try:
        f2p = {int(k): int(person) for k, person in face_to_person.items()}
    except (TypeError, ValueError):
        raise UserError(f"{path}: face_to_person must map integer face ids to person indices, "
                        f"got {face_to_person!r}") from None
    bad = v["face_id"] != np.round(v["face_id"])
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EstimatorFileError(f"{path}: {cols.where('face_id', i)}: "
                                 f"{cols.text['face_id'][i]} is not an integer id")
    ids = v["face_id"].astype(np.int64)
    unknown = sorted(set(ids.tolist()) - set(f2p))
    if unknown:
        i = int(np.flatnonzero(ids == unknown[0])[0])
        raise EstimatorFileError(f"{path}: {cols.where('face_id', i)}: face {unknown[0]} has no "
                                 f"person in face_to_person {f2p}")
    outside = sorted(k for k, person in f2p.items() if not 0 <= person < p)
    if outside:
        raise UserError(f"{path}: face_to_person maps face {outside[0]} to person "
                        f"{f2p[outside[0]]}, outside [0, {p})")
    person = np.array([f2p[k] for k in ids.tolist()], int)
    box_bad = (v["x_max"] <= v["x_min"]) | (v["y_max"] <= v["y_min"])
    if box_bad.any():
        i = int(np.flatnonzero(box_bad)[0])
        raise EstimatorFileError(f"{path}: line {cols.line[i]}, column 'x_max'/'y_max': empty "
                                 f"face box")
    _check_confidence(path, cols)
    t = _num_frames([(path, cols, frames)], num_frames)
    fr = frames.astype(int)
    _check_unique(path, cols, fr * p + person,
                  lambda k: f"person {k % p} on frame {k // p}")
    scale = np.pi / 180 if degrees else 1.0
    yaw, pitch, conf = np.zeros((t, p)), np.zeros((t, p)), np.zeros((t, p))
    valid = np.zeros((t, p), bool)
    yaw[fr, person] = v["yaw"] * scale
    pitch[fr, person] = v["pitch"] * scale
    conf[fr, person] = v.get("confidence", np.ones(len(fr)))
    valid[fr, person] = True
    return _table(yaw, pitch, valid, conf, fps, seat_azimuths, facilitator_person,
                  facilitator_type, f"l2cs:{path}", name)


def _openface_angles(cols: _Columns, use: str) -> tuple[np.ndarray, np.ndarray]:
    """OpenFace (x, y) angles: the gaze / head-pose columns, or from the eye vectors."""
    v = cols.values
    if use == "head":
        return v["pose_Ry"], v["pose_Rx"]
    if "gaze_angle_x" in v and "gaze_angle_y" in v:
        return v["gaze_angle_x"], v["gaze_angle_y"]
    # OpenFace GazeAnalyser::GetGazeAngle: the mean of the two eye vectors.
    g = [(v[f"gaze_0_{a}"] + v[f"gaze_1_{a}"]) / 2 for a in "xyz"]
    return np.arctan2(g[0], -g[2]), np.arctan2(g[1], -g[2])


def _select_face(path: str, cols: _Columns, face_id) -> np.ndarray:
    """Row mask of the chosen face (all rows where the file has one face or no face_id)."""
    n = len(cols.line)
    if "face_id" not in cols.values:
        if face_id is not None:
            raise EstimatorFileError(f"{path}: line 1: face_id={face_id} given but the file has "
                                     f"no 'face_id' column")
        return np.ones(n, bool)
    ids = cols.values["face_id"]
    found = sorted({int(i) if i == int(i) else float(i) for i in np.unique(ids)})
    if face_id is None:
        if len(found) > 1:
            raise EstimatorFileError(
                f"{path}: column 'face_id': {len(found)} faces {found} in one file; pass "
                f"face_id= (one id, or {{path: id}}) to choose the person's face")
        return np.ones(n, bool)
    keep = ids == face_id
    if not keep.any():
        raise EstimatorFileError(f"{path}: column 'face_id': no row for face {face_id} (faces "
                                 f"in the file: {found})")
    return keep


def import_openface(paths: dict, seat_azimuths, facilitator_person: int, facilitator_type: str,
                    fps: float = 30.0, num_frames: int | None = None, use: str = "gaze",
                    min_confidence: float = 0.5, sign_yaw: float = -1.0, sign_pitch: float = -1.0,
                    face_id: int | dict | None = None, name: str = "session") -> GazeTable:
    """OpenFace CSVs (`paths`: {file: person}) → `GazeTable`.

    `face_id`: the face to read where a file's `face_id` column holds several (one id for every
    file, or {path: id}); required then, else the rows of different faces would mix."""
    if use not in ("gaze", "head"):
        raise UserError(f"use must be 'gaze' or 'head', got {use!r}")
    num_frames = _check_num_frames(num_frames)
    if use == "gaze":
        need, any_of = ("frame", "confidence", "success"), (("gaze_angle_x", "gaze_angle_y"),
                                                            GAZE_VECTORS)
    else:
        need, any_of = ("frame", "confidence", "success", "pose_Rx", "pose_Ry"), ()

    def hint(names):
        """Which `use` reads the angle columns the file does have."""
        if use == "gaze" and {"pose_Rx", "pose_Ry"} <= set(names):
            return ("; the file has the head-pose columns pose_Rx, pose_Ry: use='head' reads "
                    "them (spec: \"use\": \"head\")")
        if use == "head" and ({"gaze_angle_x", "gaze_angle_y"} <= set(names)
                              or set(GAZE_VECTORS) <= set(names)):
            return ("; the file has eye-gaze columns: use='gaze' reads them (spec: \"use\": "
                    "\"gaze\")")
        return ""

    p = len(seat_azimuths)
    seen = {}
    files = []
    for path, person in paths.items():
        if not (isinstance(person, (int, np.integer)) and 0 <= person < p):
            raise UserError(f"{path}: person {person!r} outside [0, {p})")
        if person in seen:
            raise UserError(f"{path} and {seen[person]} are both mapped to person {person}")
        seen[person] = path
        cols = _read_columns(path, need, ("face_id",), any_of, hint)
        want = face_id.get(path) if isinstance(face_id, dict) else face_id
        keep = _select_face(path, cols, want)
        cols = _Columns({k: x[keep] for k, x in cols.values.items()},
                        {k: [s for s, m in zip(x, keep, strict=True) if m]
                         for k, x in cols.text.items()}, cols.line[keep], cols.index)
        _check_confidence(path, cols)
        frames = _frame_index(path, cols, 1)  # OpenFace frames are 1-based
        _check_unique(path, cols, frames.astype(np.int64), lambda k: f"frame {k + 1}")
        files.append((path, cols, frames, person))
    t = _num_frames([f[:3] for f in files], num_frames)
    yaw, pitch, conf = np.zeros((t, p)), np.zeros((t, p)), np.zeros((t, p))
    valid = np.zeros((t, p), bool)
    for _path, cols, frames, person in files:
        fr = frames.astype(int)
        x, y = _openface_angles(cols, use)
        yaw[fr, person] = sign_yaw * x
        pitch[fr, person] = sign_pitch * y
        c = cols.values["confidence"]
        conf[fr, person] = c
        valid[fr, person] = (cols.values["success"] > 0) & (c >= min_confidence)
    return _table(yaw, pitch, valid, conf, fps, seat_azimuths, facilitator_person,
                  facilitator_type, "openface:" + ",".join(sorted(paths)), name)
