"""The video job's parts folder `<out>.parts/`: one CSV part per finished chunk of video frames
(an internal, resumable format: `PART_HEADER`, one row per (video frame, person) with the
crop-frame gaze in radians), and `table.json`, the record that the parts were merged into
`<out>` (the table's and its sidecar's sizes and SHA-256, and the frame limit).

The rows are written (`part_rows`) and read back into the gaze table (`merge_parts`) here
alone, so the layout has one home.

Every file is written atomically, so a killed job leaves whole parts or none.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np

from data_prep import shards
from data_prep.gaze import table as gaze_table
from data_prep.video import seats as seats_lib
from data_prep.video.decode import VideoError
from ibc_jax.io import atomic_write

PART_HEADER = ("video_frame,person,yaw,pitch,detected,score,face_azimuth,face_elevation,"
               "face_size,track\n")
PART_FIELDS = PART_HEADER.count(",") + 1
PART_FORMAT = 3  # in the manifest: parts of an older layout are refused, not misread
DONE = "table.json"  # in the parts folder: the merged table's digests and frame limit


def parts_dir(out: str) -> Path:
    """`<out>.parts`: where the parts of the table `out` are kept."""
    return Path(str(out) + ".parts")


def part_path(out: str, chunk: int) -> Path:
    """The part of chunk `chunk` (from 0) of the table `out`."""
    return parts_dir(out) / f"part-{chunk:06d}.csv"


def write_part(path, lines: list[str]) -> None:
    """Write the part file `path` (the header, then `lines`, each ending in a newline)."""
    atomic_write(str(path), lambda f: f.write(PART_HEADER + "".join(lines)))


def read_part(path) -> list[str]:
    """The rows of part file `path`, each ending in a newline; VideoError naming the file when
    its header is not `PART_HEADER`."""
    with open(path, newline="") as f:
        if f.readline() != PART_HEADER:
            raise VideoError(f"{path}: not a part file of this pipeline (header != "
                             f"{PART_HEADER.strip()!r}); delete {Path(path).parent}")
        return [ln if ln.endswith("\n") else ln + "\n" for ln in f if ln.strip()]


def write_merged(out: str, max_frames: int) -> None:
    """Record that `out` and its sidecar are the merge of the parts, up to `max_frames`."""
    record = {"max_frames": max_frames, "table": shards.digest(out),
              "meta": shards.digest(gaze_table.meta_path(out))}
    atomic_write(str(parts_dir(out) / DONE), lambda f: f.write(json.dumps(record, indent=2)))


def is_merged(out: str, max_frames: int) -> bool:
    """Whether `out` is the merged table of its parts folder: recorded by `write_merged` with
    this `max_frames`, and table and sidecar unchanged since (sizes and SHA-256 as recorded)."""
    path = parts_dir(out) / DONE
    meta = gaze_table.meta_path(out)
    if not (path.exists() and os.path.exists(out) and os.path.exists(meta)):
        return False
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return (isinstance(record, dict) and record.get("max_frames") == max_frames
            and record.get("table") == shards.digest(out)
            and record.get("meta") == shards.digest(meta))


def _cell(x) -> str:
    x = float(x)
    return "nan" if math.isnan(x) else repr(x)  # repr: the float read back is the same float


def part_rows(frame_ids, picks, yaw, pitch) -> list[str]:
    """The part-file rows of one chunk: `frame_ids` [K] video frames; `picks[k][s]` the
    `FacePick` of seat s on frame k, or None (no face); `yaw`, `pitch` [K, S] the estimator's
    crop-frame (= gaze-table) angles in radians, NaN where none was estimated."""
    lines = []
    for k, fi in enumerate(frame_ids):
        for s, p in enumerate(picks[k]):
            face = ("0,0.0,nan,nan,nan,-1" if p is None else
                    f"1,{_cell(p.score)},{_cell(p.theta)},{_cell(p.phi)},{_cell(p.width)},"
                    f"{p.track}")
            lines.append(f"{int(fi)},{s},{_cell(yaw[k][s])},{_cell(pitch[k][s])},{face}\n")
    return lines


@dataclasses.dataclass(frozen=True)
class MergeInputs:
    """What `merge_parts` turns into a gaze table: part lines (sorted by video frame, then person),
    seats, video fps (Hz), stride, video path, estimator tag, whether gaze was estimated,
    frame size (W, H) px, declared/decoded frame counts, the parts folder (for messages)."""

    lines: list
    seats: seats_lib.Seats
    fps: float
    stride: int
    video: str
    tag: str
    gaze_available: bool
    frame_size: tuple
    frames: dict
    parts: Path


def merge_parts(m: MergeInputs) -> gaze_table.GazeTable:
    """Part lines -> the gaze table, with the face columns and per-person coverage."""
    if not m.lines:
        raise VideoError(f"--video '{m.video}': no frames decoded, nothing to write")
    cells = np.array([ln.rstrip("\n").split(",") for ln in m.lines], dtype=float)
    t, p = len(cells) // m.seats.num, m.seats.num
    if cells.shape[1] != PART_FIELDS or len(cells) != t * p:
        raise VideoError(f"{m.parts}: part files are not of this pipeline's layout; delete the "
                         "folder and rerun")
    cells = cells.reshape(t, p, PART_FIELDS)
    video_frames = cells[:, 0, 0].astype(np.int64)
    if (video_frames != np.arange(t) * m.stride).any() or (cells[..., 1] != np.arange(p)).any():
        raise VideoError(f"{m.parts}: part files do not hold video frames 0, {m.stride}, "
                         f"{2 * m.stride}, ... (stride {m.stride}) for each of the {p} seats; "
                         f"delete the folder and rerun")
    yaw, pitch = cells[..., 2], cells[..., 3]
    detected = cells[..., 4] > 0
    score = np.where(detected, np.clip(cells[..., 5], 0, 1), 0.0)
    box = np.where(detected[..., None], cells[..., 6:9], np.nan)
    ok = detected & (np.isfinite(yaw) & np.isfinite(pitch) if m.gaze_available else True)
    coverage = ok.mean(axis=0)
    tracks = [int(len(np.unique(cells[detected[:, s], s, 9]))) for s in range(p)]
    s = m.seats
    return gaze_table.GazeTable(
        yaw=yaw, pitch=pitch, valid=ok if m.gaze_available else np.zeros((t, p), bool),
        confidence=score, fps=m.fps / m.stride, facilitator_person=s.facilitator,
        facilitator_type=s.facilitator_type, seat_azimuths_rad=np.asarray(s.azimuths_rad),
        source=f"{m.video}:{m.tag}", face_box=box, face_score=score,
        extra={
            "seat_elevations_rad": list(s.elevations_rad), "seat_names": list(s.names),
            "seat_face_widths_rad": [s.face_width(i) for i in range(p)],
            "gaze_available": m.gaze_available, "video_fps": m.fps, "stride": m.stride,
            "frames_in_table": t, **m.frames,
            "coverage": {str(i): float(coverage[i]) for i in range(p)},
            "face_tracks": {str(i): tracks[i] for i in range(p)},
            "frame_size": list(m.frame_size),
            "conventions": "gaze-table (L2CS) angles relative to the line face -> camera, "
                           "(0, 0) = looking at the camera; gaze_table.to_world for world "
                           "azimuth/elevation. No gaze (gaze_available false): valid = 0, "
                           "confidence = face detection score (> 0 iff a face was found). "
                           "face_* columns: the picked face box's centre direction and width "
                           "(rad) and its detector score.",
        })
