"""Contact sheets: per seat, a strip of sampled seat crops with the picked face box drawn, so a
person can check the tracking at a glance (`--contact_sheets`).

Built from the written gaze table (its face columns), so the sheet shows exactly what the table
holds: for `count` table frames spread over the session, the seat crop (`SeatView`) of that
video frame, the picked face as a green box (its centre direction and width projected into the
crop), the table frame index and the detector score; no box = no face that frame.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from data_prep.video import equirect
from ibc_jax.io import atomic_write

TILE_PX = 160


def _frames(video: str, indices) -> dict:
    cap = cv2.VideoCapture(video)
    out = {}
    for i in indices:
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
        ok, fr = cap.read()
        if ok:
            out[int(i)] = fr
    cap.release()
    return out


def seat_tile(frame: np.ndarray, view, face, label: str) -> np.ndarray:
    """(TILE_PX, TILE_PX, 3) tile: the seat crop of `frame` with `face` = (azimuth, elevation,
    width) rad (or NaNs) drawn as a box, and `label` written in the corner."""
    h, w = frame.shape[:2]
    crop = equirect.perspective_crop(frame, view.theta, view.phi, view.fov, view.size, view.size)
    tile = cv2.resize(crop, (TILE_PX, TILE_PX), interpolation=cv2.INTER_AREA)
    s = TILE_PX / view.size
    if np.isfinite(face[0]):
        d = equirect.angles_to_dir(face[0], face[1])
        x, y, front = equirect.dir_to_crop_pixel(d, view.theta, view.phi, view.fov, view.size,
                                                 view.size)
        if front:
            half = face[2] / 2 * (view.size / 2) / np.tan(view.fov / 2) * s
            cx, cy = (x + 0.5) * s, (y + 0.5) * s
            cv2.rectangle(tile, (int(cx - half), int(cy - half)), (int(cx + half), int(cy + half)),
                          (0, 255, 0), 1)
    cv2.putText(tile, label, (3, TILE_PX - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 255, 255), 1,
                cv2.LINE_AA)
    return tile


def write_contact_sheets(video: str, table, views, stride: int, out_dir, count: int = 12):
    """One PNG per seat, `out_dir/seat-N.png`: `count` tiles of table frames spread evenly.
    Returns the paths written."""
    t = table.num_frames
    rows = np.unique(np.linspace(0, t - 1, min(count, t)).round().astype(int))
    frames = _frames(video, rows * stride)
    out_dir = Path(out_dir)
    paths = []
    for s, view in enumerate(views):
        tiles = []
        for r in rows:
            fr = frames.get(int(r) * stride)
            if fr is None:
                continue
            box = table.face_box[r, s]
            label = f"{r} {table.face_score[r, s]:.2f}" if np.isfinite(box[0]) else f"{r} -"
            tiles.append(seat_tile(fr, view, box, label))
        if not tiles:
            continue
        png = cv2.imencode(".png", np.concatenate(tiles, axis=1))[1].tobytes()
        path = str(out_dir / f"seat-{s}.png")
        atomic_write(path, lambda f, png=png: f.write(png), binary=True)
        paths.append(path)
    return paths
