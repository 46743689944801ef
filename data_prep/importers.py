"""Importers from gaze-estimator outputs to the gaze table (data_prep/gaze_table.py).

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
  its x grows toward the person's left, i.e. image right).

Frames with no row for a person are invalid. A malformed file raises `EstimatorFileError` naming the
file, line and column.
"""

from __future__ import annotations

import csv

import numpy as np

from data_prep.gaze_table import GazeTable
from ibc_jax.errors import UserError


class EstimatorFileError(UserError):
    """A malformed estimator file; the message names file, line and column."""


def _read_columns(path: str, required: tuple, optional: tuple = ()) -> dict[str, np.ndarray]:
    """Numeric columns of a CSV by (stripped) header name; errors name file, line, column."""
    try:
        f = open(path, newline="")
    except OSError as e:
        raise EstimatorFileError(f"{path}: cannot open ({e.strerror})") from None
    with f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise EstimatorFileError(f"{path}: line 1: empty file, expected a header")
        names = [h.strip() for h in header]
        missing = [c for c in required if c not in names]
        if missing:
            raise EstimatorFileError(f"{path}: line 1: missing column(s) {missing} (header: {names})")
        wanted = [c for c in required + optional if c in names]
        idx = {c: names.index(c) for c in wanted}
        out = {c: [] for c in wanted}
        for line, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(names):
                raise EstimatorFileError(f"{path}: line {line}: {len(row)} cells, header has "
                                   f"{len(names)}")
            for c in wanted:
                text = row[idx[c]].strip()
                try:
                    value = float(text)
                except ValueError:
                    raise EstimatorFileError(f"{path}: line {line}, column {c!r} (column "
                                       f"{idx[c] + 1}): cannot parse {text!r} as a number") \
                        from None
                if not np.isfinite(value):
                    raise EstimatorFileError(f"{path}: line {line}, column {c!r} (column "
                                       f"{idx[c] + 1}): value {text!r} is not finite")
                out[c].append(value)
    return {c: np.asarray(v, float) for c, v in out.items()}


def _check_frames(path, frames, first_line=2):
    bad = (frames < 0) | (frames != np.round(frames))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EstimatorFileError(f"{path}: line {i + first_line}, column 'frame': {frames[i]} is not a "
                           f"frame index")


def _table(yaw, pitch, valid, conf, fps, seat_azimuths, facilitator_person, facilitator_type,
           source, name):
    table = GazeTable(
        yaw=np.where(valid, yaw, np.nan), pitch=np.where(valid, pitch, np.nan), valid=valid,
        confidence=np.clip(np.where(valid, conf, 0.0), 0, 1), fps=float(fps),
        facilitator_person=int(facilitator_person), facilitator_type=facilitator_type,
        seat_azimuths_rad=np.asarray(seat_azimuths, float), source=source, name=name)
    return table.validate(name)


def import_l2cs(path: str, face_to_person: dict, seat_azimuths, facilitator_person: int,
                facilitator_type: str, fps: float = 30.0, num_frames: int | None = None,
                degrees: bool = False, name: str = "session") -> GazeTable:
    """L2CS-Net rows → `GazeTable` with `len(seat_azimuths)` people."""
    cols = _read_columns(path, ("frame", "face_id", "x_min", "y_min", "x_max", "y_max",
                                "pitch", "yaw"), ("confidence",))
    frames = cols["frame"]
    _check_frames(path, frames)
    p = len(seat_azimuths)
    ids = cols["face_id"].astype(int)
    unknown = sorted(set(ids.tolist()) - set(int(k) for k in face_to_person))
    if unknown:
        i = int(np.flatnonzero(ids == unknown[0])[0])
        raise EstimatorFileError(f"{path}: line {i + 2}, column 'face_id': face {unknown[0]} has no "
                           f"person in face_to_person {dict(face_to_person)}")
    person = np.array([face_to_person[k] for k in ids], int)
    if ((person < 0) | (person >= p)).any():
        raise EstimatorFileError(f"{path}: face_to_person maps to persons outside [0, {p})")
    box_bad = (cols["x_max"] <= cols["x_min"]) | (cols["y_max"] <= cols["y_min"])
    if box_bad.any():
        i = int(np.flatnonzero(box_bad)[0])
        raise EstimatorFileError(f"{path}: line {i + 2}, column 'x_max'/'y_max': empty face box")
    scale = np.pi / 180 if degrees else 1.0
    t = int(frames.max()) + 1 if num_frames is None else num_frames
    if len(frames) and frames.max() >= t:
        i = int(np.argmax(frames))
        raise EstimatorFileError(f"{path}: line {i + 2}, column 'frame': {int(frames[i])} >= "
                           f"num_frames {t}")
    fr = frames.astype(int)
    key = fr * p + person
    dup = np.flatnonzero(np.bincount(key, minlength=t * p) > 1)
    if len(dup):
        i = int(np.flatnonzero(key == dup[0])[1])
        raise EstimatorFileError(f"{path}: line {i + 2}, column 'face_id': second row for person "
                           f"{dup[0] % p} on frame {dup[0] // p}")
    yaw, pitch, conf = np.zeros((t, p)), np.zeros((t, p)), np.zeros((t, p))
    valid = np.zeros((t, p), bool)
    yaw[fr, person] = cols["yaw"] * scale
    pitch[fr, person] = cols["pitch"] * scale
    conf[fr, person] = cols.get("confidence", np.ones(len(fr)))
    valid[fr, person] = True
    return _table(yaw, pitch, valid, conf, fps, seat_azimuths, facilitator_person,
                  facilitator_type, f"l2cs:{path}", name)


def import_openface(paths: dict, seat_azimuths, facilitator_person: int, facilitator_type: str,
                    fps: float = 30.0, num_frames: int | None = None, use: str = "gaze",
                    min_confidence: float = 0.5, sign_yaw: float = -1.0, sign_pitch: float = -1.0,
                    name: str = "session") -> GazeTable:
    """OpenFace CSVs (`paths`: {file: person}) → `GazeTable`."""
    if use not in ("gaze", "head"):
        raise ValueError(f"use must be 'gaze' or 'head', got {use!r}")
    xcol, ycol = ("gaze_angle_x", "gaze_angle_y") if use == "gaze" else ("pose_Ry", "pose_Rx")
    p = len(seat_azimuths)
    per = {}
    for path, person in paths.items():
        if not 0 <= person < p:
            raise ValueError(f"{path}: person {person} outside [0, {p})")
        cols = _read_columns(path, ("frame", "confidence", "success", xcol, ycol))
        frames = cols["frame"] - 1  # OpenFace frames are 1-based
        _check_frames(path, frames)
        per[person] = (path, frames.astype(int), cols)
    t = num_frames or max(int(c[1].max()) + 1 for c in per.values() if len(c[1]))
    yaw, pitch, conf = np.zeros((t, p)), np.zeros((t, p)), np.zeros((t, p))
    valid = np.zeros((t, p), bool)
    for person, (path, fr, cols) in per.items():
        if len(fr) and fr.max() >= t:
            i = int(np.argmax(fr))
            raise EstimatorFileError(f"{path}: line {i + 2}, column 'frame': {fr[i] + 1} beyond "
                               f"num_frames {t}")
        yaw[fr, person] = sign_yaw * cols[xcol]
        pitch[fr, person] = sign_pitch * cols[ycol]
        conf[fr, person] = cols["confidence"]
        valid[fr, person] = (cols["success"] > 0) & (cols["confidence"] >= min_confidence)
    return _table(yaw, pitch, valid, conf, fps, seat_azimuths, facilitator_person,
                  facilitator_type, "openface:" + ",".join(sorted(paths)), name)
