"""The video job's parts folder `<out>.parts/`: one CSV part per finished chunk of video frames
(an internal, resumable format: `PART_HEADER`, one row per (video frame, person) with the
crop-frame gaze in radians), and `table.json`, the record that the parts were merged into
`<out>` (the table's and its sidecar's sizes and SHA-256, and the frame limit).

Every file is written atomically, so a killed job leaves whole parts or none.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from data_prep import shards
from data_prep.gaze import table as gaze_table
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
