"""360° video -> gaze table: decode, per-seat crop, face detection, L2CS in a face crop.

The output is a `data_prep.gaze_table` table (written by `gaze_table.write_table`). Its yaw /
pitch are the raw L2CS angles of the crop centred on the detected face, which is exactly the
gaze-table convention (relative to the line face -> camera; (0, 0) = looking at the camera);
`gaze_table.to_world(yaw, pitch, face_azimuth, face_elevation)` gives the world direction.
Without gaze (no weights) every row has `valid = 0` and NaN gaze; `confidence` keeps the face
detection score (> 0 iff a face was detected), and the meta's `coverage` the detection rate.
With `stride` > 1 the table holds every stride-th video frame, so its `fps` is video fps /
stride (meta `video_fps`, `stride`; table frame k = video frame k * stride).

Work is split into chunks of `chunk_frames` video frame indices. Each finished chunk is written
atomically to `<out>.parts/part-NNNNNN.csv` (an internal format, `PART_HEADER`); a restart
skips chunks whose part exists (the parts folder's `manifest.json` must match the run's
settings and fixes the seats), then all parts are merged into `<out>` and its sidecar.

Errors a user can fix (flags, video, seats, weights, parts folder) are `UserError`s (here
`VideoError`), checked before any heavy work where possible. A video that decodes fewer frames
than it declares is logged as a warning; the sidecar records `frames_declared` and
`frames_decoded`.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np
from absl import logging

from data_prep.gaze import table as gaze_table
from data_prep.video import equirect, faces, l2cs
from data_prep.video import seats as seats_lib
from ibc_jax.errors import UserError

WEIGHTS_HINT = ("gaze needs the L2CS-Net weights file L2CSNet_gaze360.pkl, which the user must "
                "supply (--weights=...); writing NaN gaze with valid = 0 and the face detection "
                "score as confidence")
# Part files (internal, resumable): one row per (video frame, person), crop-frame gaze.
PART_HEADER = "video_frame,person,yaw,pitch,detected,score\n"
PART_FORMAT = 2  # in the manifest: parts of an older layout are refused, not misread


class VideoError(UserError):
    """A bad video, flag value or parts folder (the message names it)."""


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    video: str
    out: str
    weights: str | None = None
    seats: str | None = None
    chunk_frames: int = 300
    max_frames: int | None = None
    stride: int = 1
    detector: str = "haar"
    yunet_model: str | None = None
    l2cs_arch: str = "full"  # 'full' (ResNet-50) | 'tiny' (tests)
    bins: str = "gaze360"  # 'gaze360' | 'mpiigaze'
    batch_size: int = 8
    seat_fov_deg: float = 75.0
    face_margin: float = 1.3
    face_size: int = 224
    discover_frames: int = 8
    facilitator_seat: int = 0
    facilitator_type: str = "unknown"
    progress: bool = True

    def validate(self):
        """Cheap checks of every setting (values, that the named files exist); raises
        VideoError. The facilitator type is checked in `run` once the seats are known."""
        if not self.video:
            raise VideoError("--video (equirectangular 360° video) is required")
        if not self.out:
            raise VideoError("--out (gaze table CSV path) is required")
        for flag, minimum in (("chunk_frames", 1), ("stride", 1), ("batch_size", 1),
                              ("discover_frames", 1), ("face_size", 1),
                              ("facilitator_seat", 0)):
            v = getattr(self, flag)
            if v < minimum:
                raise VideoError(f"--{flag} must be >= {minimum}, got {v}")
        if self.max_frames is not None and self.max_frames < 1:
            raise VideoError(f"--max_frames must be >= 1, got {self.max_frames}")
        if not 0 < self.seat_fov_deg < 180:
            raise VideoError(f"--seat_fov_deg must be in (0, 180), got {self.seat_fov_deg}")
        if not self.face_margin > 0:
            raise VideoError(f"--face_margin must be > 0, got {self.face_margin}")
        if self.l2cs_arch not in ("full", "tiny"):
            raise VideoError(f"--l2cs_arch must be 'full' or 'tiny', got {self.l2cs_arch!r}")
        if self.bins not in ("gaze360", "mpiigaze"):
            raise VideoError(f"--bins must be 'gaze360' or 'mpiigaze', got {self.bins!r}")
        if self.detector not in ("haar", "yunet"):
            raise VideoError(f"--detector must be 'haar' or 'yunet', got {self.detector!r}")
        if self.facilitator_type not in ("unknown", *gaze_table.FACILITATOR_TYPES):
            raise VideoError(f"--facilitator_type must be one of "
                             f"{gaze_table.FACILITATOR_TYPES}, got {self.facilitator_type!r}")
        files = [("video", self.video), ("weights", self.weights), ("seats", self.seats)]
        if self.detector == "yunet":
            if not self.yunet_model:
                raise VideoError("--detector=yunet needs --yunet_model (a user-supplied ONNX "
                                 "file, e.g. face_detection_yunet_2023mar.onnx)")
            files.append(("yunet_model", self.yunet_model))
        for flag, path in files:
            if path and not os.path.isfile(path):
                raise VideoError(f"--{flag} '{path}' not found" if not os.path.exists(path)
                                 else f"--{flag} '{path}' is not a file")


def bin_spec(name: str) -> l2cs.BinSpec:
    return {"gaze360": l2cs.GAZE360, "mpiigaze": l2cs.MPIIGAZE}[name]


def make_arch(cfg: PipelineConfig) -> l2cs.L2CSArch:
    b = bin_spec(cfg.bins)
    return l2cs.L2CSArch.full(b) if cfg.l2cs_arch == "full" else l2cs.L2CSArch.tiny(b)


def build_estimator(cfg: PipelineConfig):
    """GazeEstimator from the user's weights file, or None when no weights are given."""
    if not cfg.weights:
        return None
    from data_prep.video import convert

    arch = make_arch(cfg)
    variables = convert.load_l2cs_weights(cfg.weights, arch)
    return l2cs.GazeEstimator(arch, variables, bin_spec(cfg.bins), cfg.batch_size)


def open_video(path: str):
    """-> (cv2.VideoCapture, fps, frame_count or -1, width, height); clear errors."""
    if not os.path.isfile(path):
        raise VideoError(f"--video '{path}' not found")
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise VideoError(f"--video '{path}': OpenCV cannot open it (unsupported codec/container?)")
    fps = cap.get(cv2.CAP_PROP_FPS)
    if not fps or not math.isfinite(fps) or fps <= 0:
        cap.release()
        raise VideoError(f"--video '{path}': no valid frame rate (CAP_PROP_FPS = {fps})")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or -1)
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    if w != 2 * h:
        cap.release()
        raise VideoError(f"--video '{path}': {w}x{h} is not equirectangular (needs W = 2H)")
    return cap, float(fps), n, w, h


def sample_frames(path: str, count: int, total: int, k: int):
    """`k` frames spread evenly over the first `total` frames (for seat discovery)."""
    cap = cv2.VideoCapture(path)
    idx = np.unique(np.linspace(0, max(total - 1, 0), max(1, k)).round().astype(int))
    out = []
    for i in idx:
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
        ok, fr = cap.read()
        if ok:
            out.append(fr)
    cap.release()
    if not out:
        raise VideoError(f"--video '{path}': could not decode any frame")
    return out


class SeatProcessor:
    """Per-frame work for fixed seats: seat crops (precomputed maps), face detection,
    face-centred crops. Pure w.r.t. its inputs; holds only cached remap tables."""

    def __init__(self, seats: seats_lib.Seats, width: int, height: int, detector,
                 seat_fov_deg: float, face_margin: float, face_size: int, source: str = "video"):
        self.seats, self.w, self.h, self.detector = seats, width, height, detector
        self.source = source
        self.fov = math.radians(seat_fov_deg)
        self.size = int(np.clip(equirect.native_crop_width(width, self.fov), 160, 640))
        self.maps = [equirect.crop_maps(width, height, a, e, self.fov, self.size, self.size)
                     for a, e in zip(seats.azimuths_rad, seats.elevations_rad, strict=False)]
        self.face_margin, self.face_size = face_margin, face_size

    def detect(self, frame: np.ndarray):
        """-> list over seats of (theta_f, phi_f, score, padded_frame-crop or None)."""
        if frame.shape[:2] != (self.h, self.w):
            raise VideoError(f"--video '{self.source}': frame size {frame.shape[1]}x"
                             f"{frame.shape[0]} changed mid-video (was {self.w}x{self.h})")
        padded = equirect.pad_wrap(frame)
        out = []
        for s, maps in enumerate(self.maps):
            crop = equirect.remap_padded(padded, maps)
            boxes, scores = self.detector(crop)
            j = faces.pick_central(boxes, scores, self.size, self.size)
            if j < 0:
                out.append(None)
                continue
            th, ph, width = faces.box_to_angles(boxes[j], self.seats.azimuths_rad[s],
                                                self.seats.elevations_rad[s], self.fov,
                                                self.size, self.size)
            fov = float(np.clip(width * self.face_margin, math.radians(3), math.radians(120)))
            fmaps = equirect.crop_maps(self.w, self.h, th, ph, fov, self.face_size, self.face_size)
            out.append((th, ph, float(scores[j]), equirect.remap_padded(padded, fmaps)))
        return out


def _f(x) -> str:
    x = float(x)
    return "nan" if math.isnan(x) else repr(x)


def _chunk_rows(frame_ids, dets, seats, estimator):
    """Part-file lines for one chunk. dets[k][s] is None or (theta, phi, score, face_crop).

    yaw / pitch are the estimator's crop-frame (= gaze-table, face-relative) angles."""
    found = [(k, s) for k, d in enumerate(dets) for s in range(seats.num) if d[s] is not None]
    yaw = np.full((len(dets), seats.num), np.nan)
    pitch = np.full_like(yaw, np.nan)
    if estimator is not None and found:
        cy, cp = estimator([dets[k][s][3] for k, s in found])
        for n, (k, s) in enumerate(found):
            yaw[k, s], pitch[k, s] = float(cy[n]), float(cp[n])
    lines = []
    for k, fi in enumerate(frame_ids):
        for s in range(seats.num):
            d = dets[k][s]
            lines.append(f"{int(fi)},{s},{_f(yaw[k, s])},{_f(pitch[k, s])},{int(d is not None)},"
                         f"{_f(d[2] if d is not None else 0.0)}\n")
    return lines


def _write_part(path, lines) -> None:
    gaze_table.atomic_write(str(path), lambda f: f.write(PART_HEADER + "".join(lines)))


def _read_part(path) -> list[str]:
    with open(path, newline="") as f:
        if f.readline() != PART_HEADER:
            raise VideoError(f"{path}: not a part file of this pipeline (header != "
                             f"{PART_HEADER.strip()!r}); delete {Path(path).parent}")
        return [ln if ln.endswith("\n") else ln + "\n" for ln in f if ln.strip()]


def _file_sig(path):
    if not path:
        return None
    st = os.stat(path)
    return {"path": os.path.abspath(path), "bytes": st.st_size}


def _manifest(cfg: PipelineConfig, seats, estimator_tag: str) -> dict:
    return {"video": _file_sig(cfg.video), "weights": _file_sig(cfg.weights),
            "estimator": estimator_tag, "stride": cfg.stride, "chunk_frames": cfg.chunk_frames,
            "detector": cfg.detector, "l2cs_arch": cfg.l2cs_arch, "bins": cfg.bins,
            "seat_fov_deg": cfg.seat_fov_deg, "face_margin": cfg.face_margin,
            "face_size": cfg.face_size, "seats": _seats_exact(seats), "part_format": PART_FORMAT}


def _seats_exact(seats: seats_lib.Seats) -> dict:
    """Seats as exact radians (JSON floats round-trip), so a resumed run is bit-identical."""
    return {"azimuths_rad": list(seats.azimuths_rad), "elevations_rad": list(seats.elevations_rad),
            "facilitator": seats.facilitator, "names": list(seats.names),
            "facilitator_type": seats.facilitator_type}


def parts_dir(out: str) -> Path:
    return Path(str(out) + ".parts")


def part_path(out: str, chunk: int) -> Path:
    return parts_dir(out) / f"part-{chunk:06d}.csv"


def _resolve_seats(cfg, parts):
    """-> (seats from the seats file or the parts' manifest, or None: discover them; the
    saved manifest or None). Reads files only: cheap, so run() calls it before heavy work."""
    saved = None
    mpath = parts / "manifest.json"
    if mpath.exists():
        try:
            with open(mpath) as f:
                saved = json.load(f)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise VideoError(f"{mpath}: unreadable manifest ({e}); delete {parts}") from None
        if not isinstance(saved, dict):
            raise VideoError(f"{mpath}: not a manifest of this pipeline; delete {parts}")
    if cfg.seats:
        s = seats_lib.load_seats_json(cfg.seats)
        if cfg.facilitator_type != "unknown":
            s = dataclasses.replace(s, facilitator_type=cfg.facilitator_type)
        return s, saved
    if saved and saved.get("seats"):
        logging.info("resume: using the seats saved in %s", mpath)
        d = saved["seats"]
        try:
            s = seats_lib.Seats(tuple(d["azimuths_rad"]), tuple(d["elevations_rad"]),
                                d["facilitator"], tuple(d["names"]), d["facilitator_type"])
        except (KeyError, TypeError, ValueError) as e:
            raise VideoError(f"{mpath}: bad saved seats ({e}); delete {parts}") from None
        return s, saved
    return None, saved


MIN_PEOPLE = 2  # a gaze table has at least two people


def _check_seat_count(seats: seats_lib.Seats, source: str) -> None:
    if seats.num < MIN_PEOPLE:
        raise VideoError(f"{source} gives {seats.num} seat(s); a gaze table needs at least "
                         f"{MIN_PEOPLE} people")


def _check_facilitator_type(ftype: str, cfg: PipelineConfig) -> None:
    if ftype not in gaze_table.FACILITATOR_TYPES:
        where = (f"the seats file '{cfg.seats}' or --facilitator_type" if cfg.seats
                 else "--facilitator_type")
        raise VideoError(f"facilitator type {ftype!r} ({where}) must be one of "
                         f"{gaze_table.FACILITATOR_TYPES}")


def run(cfg: PipelineConfig, gaze_estimator=None, detector=None) -> dict:
    """Run the pipeline; returns a summary dict (rows, coverage, timings, paths).

    gaze_estimator: optional callable(list of BGR face crops) -> (yaw, pitch) crop-frame rad,
    used when cfg.weights is None (tests / benchmarks inject random-weight models here).
    Settings, video, seats file and weights are checked (UserErrors) before seat discovery
    or any frame is processed.
    """
    cfg.validate()
    t_start = time.time()
    parts = parts_dir(cfg.out)
    cap, fps, n_total, width, height = open_video(cfg.video)
    try:
        return _run(cfg, gaze_estimator, detector, cap, fps, n_total, width, height, parts,
                    t_start)
    finally:
        cap.release()


def _run(cfg, gaze_estimator, detector, cap, fps, n_total, width, height, parts, t_start):
    from tqdm import tqdm

    seats, saved = _resolve_seats(cfg, parts)
    if seats is not None:
        _check_seat_count(seats, f"the seats file '{cfg.seats}'" if cfg.seats
                          else f"{parts / 'manifest.json'}")
    _check_facilitator_type(seats.facilitator_type if seats else cfg.facilitator_type, cfg)
    detector = detector or faces.make_detector(cfg.detector, cfg.yunet_model)
    estimator = build_estimator(cfg) if cfg.weights else gaze_estimator
    if cfg.weights:
        tag = f"l2cs-{cfg.bins}"
    elif estimator is not None:
        tag = f"l2cs-{cfg.bins}-injected"
    else:
        tag = "detection-only"
        logging.warning(WEIGHTS_HINT)
    limit = cfg.max_frames if cfg.max_frames is not None else (1 << 62)

    if seats is None:
        logging.info("discovering seats from %d sampled frames", cfg.discover_frames)
        total = n_total if n_total > 0 else cfg.discover_frames
        frames = sample_frames(cfg.video, cfg.discover_frames, total, cfg.discover_frames)
        seats = seats_lib.discover_seats(frames, detector, facilitator=cfg.facilitator_seat,
                                         facilitator_type=cfg.facilitator_type)
        _check_seat_count(seats, f"seat discovery in --video '{cfg.video}' (pass --seats)")
    manifest = _manifest(cfg, seats, tag)
    if saved is not None and saved != manifest:
        diff = sorted(k for k in manifest if saved.get(k) != manifest[k])
        raise VideoError(
            f"{parts}: existing partial results were made with different settings ({diff}); "
            f"delete {parts} or choose another --out")
    parts.mkdir(parents=True, exist_ok=True)
    gaze_table.atomic_write(str(parts / "manifest.json"),
                            lambda f: f.write(json.dumps(manifest, indent=2)))
    logging.info("seats (deg): %s; facilitator = %d",
                 [round(math.degrees(a), 1) for a in seats.azimuths_rad], seats.facilitator)

    proc = SeatProcessor(seats, width, height, detector, cfg.seat_fov_deg, cfg.face_margin,
                         cfg.face_size, source=cfg.video)
    total_frames = min(n_total if n_total > 0 else limit, limit)
    total_frames = None if total_frames >= (1 << 62) else total_frames  # unknown length
    bar = tqdm(total=total_frames, unit="frame", disable=not cfg.progress, dynamic_ncols=True)
    chunk, frame_idx, eof = 0, 0, False
    skipped, written, partial_lines = [], [], []
    processed_frames = 0
    while not eof and frame_idx < limit:
        start, end = chunk * cfg.chunk_frames, (chunk + 1) * cfg.chunk_frames
        if part_path(cfg.out, chunk).exists():
            while frame_idx < end:
                if not cap.grab():
                    eof = True
                    break
                frame_idx += 1
                bar.update(1)
            skipped.append(chunk)
            chunk += 1
            continue
        ids, dets = [], []
        while frame_idx < min(end, limit):
            ok, frame = cap.read()
            if not ok:
                eof = True
                break
            if frame_idx % cfg.stride == 0:
                ids.append(frame_idx)
                dets.append(proc.detect(frame))
                processed_frames += 1
            frame_idx += 1
            bar.update(1)
        lines = _chunk_rows(ids, dets, seats, estimator)
        if frame_idx >= end or eof:
            if ids or start < frame_idx:
                _write_part(part_path(cfg.out, chunk), lines)
                written.append(chunk)
        else:
            partial_lines = lines  # stopped by --max_frames mid-chunk: not a finished part
        chunk += 1
    bar.close()
    frames = {"frames_declared": n_total if n_total > 0 else None, "frames_decoded": frame_idx}
    if n_total > 0 and frame_idx < min(n_total, limit):
        logging.warning(
            "--video '%s' declares %d frames but only %d could be decoded (truncated or damaged "
            "file?): the table covers video frames 0..%d only", cfg.video, n_total, frame_idx,
            frame_idx - 1)

    # Merge every finished part below the frame limit, in chunk order, plus a partial tail.
    all_lines = []
    for c in range(chunk):
        p = part_path(cfg.out, c)
        if p.exists():
            all_lines += [ln for ln in _read_part(p) if int(ln.split(",", 1)[0]) < limit]
    all_lines += partial_lines
    table = _merge(all_lines, seats, fps, cfg, tag, estimator is not None, (width, height),
                   frames)
    gaze_table.write_table(table, cfg.out)
    coverage = {s: table.extra["coverage"][str(s)] for s in range(seats.num)}
    frames_seen = table.num_frames
    meta_file = gaze_table.meta_path(cfg.out)
    elapsed = time.time() - t_start
    logging.info("wrote %s (%d rows) and %s in %.1f s", cfg.out, len(all_lines), meta_file,
                 elapsed)
    for s in range(seats.num):
        logging.info("coverage person %d (%s, az %.1f°): %.1f%% of %d frames", s, seats.role(s),
                     math.degrees(seats.azimuths_rad[s]), 100 * coverage[s], frames_seen)
    if estimator is None:
        logging.warning(WEIGHTS_HINT)
    return {"out": cfg.out, "meta": str(meta_file), "rows": len(all_lines),
            "frames_in_table": frames_seen, "frames_processed": processed_frames,
            "chunks_written": written, "chunks_skipped": skipped, "coverage": coverage,
            "seats": seats, "seconds": elapsed, **frames}


def _merge(lines, seats, fps, cfg, tag, gaze_available, frame_size, frames
           ) -> gaze_table.GazeTable:
    """Part lines (sorted by video frame, then person) -> the gaze table. `frames`: the
    `frames_declared` / `frames_decoded` counts for the sidecar."""
    if not lines:
        raise VideoError(f"--video '{cfg.video}': no frames decoded, nothing to write")
    cells = np.array([ln.rstrip("\n").split(",") for ln in lines], dtype=float)
    t, p = len(cells) // seats.num, seats.num
    cells = cells.reshape(t, p, 6)
    video_frames = cells[:, 0, 0].astype(np.int64)
    if (video_frames != np.arange(t) * cfg.stride).any() or (cells[..., 1] != np.arange(p)).any():
        raise VideoError(f"{parts_dir(cfg.out)}: part files do not hold every {cfg.stride}-th "
                         f"frame for each of the {p} seats; delete the folder and rerun")
    yaw, pitch = cells[..., 2], cells[..., 3]
    detected = cells[..., 4] > 0
    ok = detected & (np.isfinite(yaw) & np.isfinite(pitch) if gaze_available else True)
    coverage = ok.mean(axis=0)
    return gaze_table.GazeTable(
        yaw=yaw, pitch=pitch, valid=ok if gaze_available else np.zeros((t, p), bool),
        confidence=np.where(detected, np.clip(cells[..., 5], 0, 1), 0.0),
        fps=fps / cfg.stride, facilitator_person=seats.facilitator,
        facilitator_type=seats.facilitator_type, seat_azimuths_rad=np.asarray(seats.azimuths_rad),
        source=f"{cfg.video}:{tag}",
        extra={
            "seat_elevations_rad": list(seats.elevations_rad), "seat_names": list(seats.names),
            "gaze_available": gaze_available, "video_fps": fps, "stride": cfg.stride,
            "frames_in_table": t, **frames,
            "coverage": {str(s): float(coverage[s]) for s in range(p)},
            "frame_size": list(frame_size),
            "conventions": "gaze-table (L2CS) angles relative to the line face -> camera, "
                           "(0, 0) = looking at the camera; gaze_table.to_world for world "
                           "azimuth/elevation. No gaze (gaze_available false): valid = 0, "
                           "confidence = face detection score (> 0 iff a face was found).",
        })
