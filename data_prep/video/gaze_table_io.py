"""Gaze-table CSV (+ `.meta.json` sidecar) writing and reading, atomically.

One row per (frame, person):
  frame (int, 0-based), time_s (s), person (seat index), role (facilitator|participant),
  seat_azimuth_rad, yaw (world azimuth of gaze, rad, + right), pitch (world elevation, rad,
  + up), valid (0/1), confidence ([0, 1]).
Sidecar `<table stem>.meta.json` (e.g. gaze.csv -> gaze.meta.json): fps, num_people,
facilitator_type, facilitator_person, seat_azimuths_rad, source, and extras.
"""
from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

COLUMNS = ("frame", "time_s", "person", "role", "seat_azimuth_rad", "yaw", "pitch", "valid",
           "confidence")
HEADER = ",".join(COLUMNS) + "\n"
ROLES = ("facilitator", "participant")
REQUIRED_META = ("fps", "num_people", "facilitator_type", "facilitator_person",
                 "seat_azimuths_rad", "source")


def meta_path(table_path) -> Path:
    """gaze.csv -> gaze.meta.json (sidecar of a gaze table)."""
    p = Path(table_path)
    return p.with_name(p.stem + ".meta.json") if p.suffix == ".csv" else Path(str(p) + ".meta.json")


def _f(x: float) -> str:
    x = float(x)
    return "nan" if math.isnan(x) else repr(x)


def format_row(frame, time_s, person, role, seat_az, yaw, pitch, valid, confidence) -> str:
    """One CSV line (with newline) in COLUMNS order."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return (f"{int(frame)},{_f(time_s)},{int(person)},{role},{_f(seat_az)},{_f(yaw)},"
            f"{_f(pitch)},{int(bool(valid))},{_f(confidence)}\n")


def atomic_write_text(path, text: str) -> None:
    """Write text to `path` via a temp file in the same folder + os.replace (never half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_lines(path, lines) -> None:
    """Atomic CSV with header + preformatted row lines."""
    atomic_write_text(path, HEADER + "".join(lines))


def write_meta(table_path, meta: dict) -> Path:
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"gaze-table meta is missing fields {missing}")
    p = meta_path(table_path)
    atomic_write_text(p, json.dumps(meta, indent=2, allow_nan=False) + "\n")
    return p


def read_rows(path) -> list[str]:
    """Row lines (with newline, header dropped) of a gaze-table CSV; checks the header."""
    with open(path, newline="") as f:
        header = f.readline()
        if header != HEADER:
            raise ValueError(f"{path}: header {header.strip()!r} != expected {HEADER.strip()!r}")
        return [ln if ln.endswith("\n") else ln + "\n" for ln in f if ln.strip()]


def read_gaze_table(path) -> dict[str, np.ndarray]:
    """CSV -> {column: array} (ints for frame/person/valid, str for role, float otherwise)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) != COLUMNS:
            raise ValueError(f"{path}: columns {header} != expected {list(COLUMNS)}")
        rows = list(reader)
    cols = list(zip(*rows, strict=False)) if rows else [()] * len(COLUMNS)
    out = {}
    for name, vals in zip(COLUMNS, cols, strict=False):
        if name in ("frame", "person", "valid"):
            out[name] = np.array([int(v) for v in vals], np.int64)
        elif name == "role":
            out[name] = np.array(vals, dtype=str)
        else:
            out[name] = np.array([float(v) for v in vals], np.float64)
    return out


def read_meta(table_path) -> dict:
    with open(meta_path(table_path)) as f:
        return json.load(f)
