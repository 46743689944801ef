"""360° video -> gaze table: decode, per-seat crop, face detection, L2CS in a face crop.

The output is a `data_prep.gaze.table` table (written by `gaze_table.write_table`). Its yaw /
pitch are the raw L2CS angles of the crop centred on the detected face, which is exactly the
gaze-table convention (relative to the line face -> camera; (0, 0) = looking at the camera);
`gaze_table.to_world(yaw, pitch, face_azimuth, face_elevation)` gives the world direction.
Without gaze (no weights) every row has `valid = 0` and NaN gaze; `confidence` keeps the face
detection score (> 0 iff a face was detected), and the meta's `coverage` the detection rate.
With `stride` > 1 the table holds every stride-th video frame, so its `fps` is video fps /
stride (meta `video_fps`, `stride`; table frame k = video frame k * stride).

Work is split into chunks of `chunk_frames` video frame indices. Each finished chunk is written
atomically to `<out>.parts/part-NNNNNN.csv` (an internal format, `data_prep.video.parts`); a restart
skips chunks whose part exists (the parts folder's `manifest.json` must match the run's
settings and fixes the seats), then all parts are merged into `<out>` and its sidecar, and
`<out>.parts/table.json` records the merged table's digests (`table_done`). The stages
(`prepare`, `read_chunk`, `finish`) are also run chunk by chunk on Apache Beam workers
(`data_prep.video.beam`), which skips a table `table_done` says is finished.

Errors a user can fix (flags, video, seats, weights, parts folder) are `UserError`s (here
`decode.VideoError`), checked before any heavy work where possible. A video that decodes fewer frames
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
from data_prep.video import faces, l2cs, seat_discovery
from data_prep.video import seats as seats_lib
from data_prep.video.decode import VideoError, open_video, sample_frames
from data_prep.video.parts import (
    PART_FORMAT,
    MergeInputs,
    is_merged,
    merge_parts,
    part_path,
    part_rows,
    parts_dir,
    read_part,
    write_merged,
    write_part,
)
from data_prep.video.seat_processor import SeatProcessor
from ibc_jax.io import atomic_write, check_writable, lock, remove_litter

WEIGHTS_HINT = ("gaze needs the L2CS-Net weights file L2CSNet_gaze360.pkl, which the user must "
                "supply (--weights=...); writing NaN gaze with valid = 0 and the face detection "
                "score as confidence")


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
    contact_sheets: bool = False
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
        problem = gaze_table.label_problem(self.facilitator_type)
        if problem:
            raise VideoError(f"--facilitator_type {problem}")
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
    est = l2cs.GazeEstimator(arch, variables, bin_spec(cfg.bins), cfg.batch_size)
    logging.info("L2CS: faces split over %d %s device(s), batch %d", est.mesh.size,
                 est.mesh.devices.flat[0].platform, est.batch_size)
    return est


def _chunk_rows(frame_ids, dets, num_seats: int, estimator) -> list[str]:
    """Part rows for one chunk (`parts.part_rows`). dets[k][s] is None or (FacePick, face
    crop); all faces of the chunk (several frames) go to the estimator in one call, whose yaw /
    pitch are crop-frame (= gaze-table, face-relative) angles in radians."""
    found = [(k, s) for k, d in enumerate(dets) for s in range(num_seats) if d[s] is not None]
    yaw = np.full((len(dets), num_seats), np.nan)
    pitch = np.full_like(yaw, np.nan)
    if estimator is not None and found:
        cy, cp = estimator([dets[k][s][1] for k, s in found])
        for n, (k, s) in enumerate(found):
            yaw[k, s], pitch[k, s] = float(cy[n]), float(cp[n])
    picks = [[None if d is None else d[0] for d in frame] for frame in dets]
    return part_rows(frame_ids, picks, yaw, pitch)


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
            "facilitator_type": seats.facilitator_type,
            "face_widths_rad": list(seats.face_widths_rad)}


def seats_out_path(out: str) -> str:
    """Where discovered seats are written (`gaze.csv` -> `gaze.seats.json`), for --seats."""
    return (out[:-4] if out.endswith(".csv") else out) + ".seats.json"


def contact_dir(out: str) -> Path:
    return Path((out[:-4] if out.endswith(".csv") else out) + ".contact")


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
                                d["facilitator"], tuple(d["names"]), d["facilitator_type"],
                                tuple(d.get("face_widths_rad", ())))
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
    """The facilitator's label: given (not the placeholder 'unknown') and a sane identifier
    (`gaze_table.check_label`: the simulator's types or a lab's own, e.g. 'robot')."""
    where = (f"the seats file '{cfg.seats}' or --facilitator_type" if cfg.seats
             else "--facilitator_type")
    if ftype == "unknown":
        raise VideoError(f"facilitator type 'unknown' ({where}) must be given: a label such as "
                         f"{', '.join(gaze_table.FACILITATOR_TYPES)} or your own (e.g. robot)")
    problem = gaze_table.label_problem(ftype)
    if problem:
        raise VideoError(f"facilitator type ({where}) {problem}")


@dataclasses.dataclass
class Video:
    """An open video: capture, frame rate (Hz), declared frame count (-1 = unknown), size (px)."""

    path: str
    cap: cv2.VideoCapture
    fps: float
    declared: int
    width: int
    height: int


def run(cfg: PipelineConfig, gaze_estimator=None, detector=None) -> dict:
    """Run the pipeline; returns a summary dict (rows, coverage, timings, paths).

    gaze_estimator: optional callable(list of BGR face crops) -> (yaw, pitch) crop-frame rad,
    used when cfg.weights is None (tests / benchmarks inject random-weight models here).
    detector: optional face detector (see `faces`), default `cfg.detector`.
    Settings, video, seats file and weights are checked (UserErrors) before seat discovery
    or any frame is processed. One job per output: the run holds `<out>.lock` (a second job
    gets a `LockedError` naming it and the holder's PID) and, under it, removes the temp files
    a killed run left (of the table, its sidecar, seats file and parts).
    """
    cfg.validate()
    t_start = time.time()
    video = Video(cfg.video, *open_video(cfg.video))
    try:
        out_dir = os.path.dirname(os.path.abspath(cfg.out))
        check_writable(out_dir, "the directory of --out")
        with lock(f"{cfg.out}.lock", f"the video pipeline's output {cfg.out}"):
            stems = [os.path.basename(p) for p in (cfg.out, gaze_table.meta_path(cfg.out),
                                                     seats_out_path(cfg.out))]
            remove_litter(out_dir, tuple(f"{stem}.tmp-*" for stem in stems),
                          "a killed video run")
            remove_litter(str(parts_dir(cfg.out)), ("*.tmp-*",), "a killed video run")
            return _run(cfg, video, gaze_estimator, detector, t_start)
    finally:
        video.cap.release()


def _run(cfg: PipelineConfig, video: Video, gaze_estimator, detector, t_start: float) -> dict:
    parts = parts_dir(cfg.out)
    seats, saved = _resolve_seats(cfg, parts)
    _check_inputs(cfg, seats, parts)
    detector = detector or faces.make_detector(cfg.detector, cfg.yunet_model)
    estimator, tag = _setup_estimator(cfg, gaze_estimator)
    seats = _final_seats(cfg, video, seats, detector)
    _write_manifest(cfg, parts, seats, tag, saved)
    proc = SeatProcessor(seats, video.width, video.height, detector, cfg.seat_fov_deg,
                         cfg.face_margin, cfg.face_size, source=cfg.video)
    loop = _process_chunks(cfg, video, proc, estimator)
    return finish(cfg, video, seats, tag, estimator is not None, loop, t_start)


def prepare(cfg: PipelineConfig, video: Video, detector, tag: str) -> seats_lib.Seats:
    """The steps of `run` before the first frame, for a caller that runs the chunks itself
    (`data_prep.video.beam`): the seats (seats file, parts manifest or discovery, written to
    `seats_out_path`), checked, and the parts folder's manifest (refused when existing parts
    were made with other settings, else written). `tag`: `estimator_tag(cfg, ...)`."""
    parts = parts_dir(cfg.out)
    seats, saved = _resolve_seats(cfg, parts)
    _check_inputs(cfg, seats, parts)
    seats = _final_seats(cfg, video, seats, detector)
    _write_manifest(cfg, parts, seats, tag, saved)
    return seats


def table_done(cfg: PipelineConfig) -> bool:
    """Whether `cfg.out` is the finished table of its parts folder: written by `finish` with
    this --max_frames, and table and sidecar unchanged since (`parts.is_merged`). Call after
    `prepare`, which refuses a parts folder of other settings."""
    return is_merged(cfg.out, cfg.max_frames)


def estimator_tag(cfg: PipelineConfig, injected: bool = False) -> str:
    """What the manifest and the table's `source` call the gaze estimator."""
    if cfg.weights:
        return f"l2cs-{cfg.bins}"
    return f"l2cs-{cfg.bins}-injected" if injected else "detection-only"


def finish(cfg: PipelineConfig, video: Video, seats: seats_lib.Seats, tag: str,
           gaze_available: bool, loop: LoopResult, t_start: float) -> dict:
    """The steps of `run` after the last chunk: every finished part (+ a tail cut by
    --max_frames) merged into the gaze table and its sidecar (written atomically), contact
    sheets if asked, the logged report; returns `run`'s summary."""
    frames = _decoded_counts(cfg, video, loop.frames_decoded)
    lines = _collect_lines(cfg, loop)
    table = merge_parts(MergeInputs(
        lines=lines, seats=seats, fps=video.fps, stride=cfg.stride, video=cfg.video, tag=tag,
        gaze_available=gaze_available, frame_size=(video.width, video.height), frames=frames,
        parts=parts_dir(cfg.out)))
    gaze_table.write_table(table, cfg.out)
    write_merged(cfg.out, cfg.max_frames)
    sheets = []
    if cfg.contact_sheets:
        proc = SeatProcessor(seats, video.width, video.height, None, cfg.seat_fov_deg,
                             cfg.face_margin, cfg.face_size, source=cfg.video)
        sheets = _contact_sheets(cfg, table, proc)
    return _report(cfg, seats, table, loop, frames, len(lines), gaze_available, t_start, sheets)


def _check_inputs(cfg: PipelineConfig, seats, parts: Path) -> None:
    """Seat count (when known) and facilitator type, before any heavy work."""
    if seats is not None:
        source = f"the seats file '{cfg.seats}'" if cfg.seats else f"{parts / 'manifest.json'}"
        _check_seat_count(seats, source)
        seats_lib.check_separation(seats, source, math.radians(cfg.seat_fov_deg))
    _check_facilitator_type(seats.facilitator_type if seats else cfg.facilitator_type, cfg)


def _setup_estimator(cfg: PipelineConfig, injected):
    """-> (estimator or None, tag for the manifest and the table's `source`)."""
    tag = estimator_tag(cfg, injected is not None)
    if cfg.weights:
        return build_estimator(cfg), tag
    if injected is not None:
        return injected, tag
    logging.warning(WEIGHTS_HINT)
    return None, tag


def _final_seats(cfg: PipelineConfig, video: Video, seats, detector) -> seats_lib.Seats:
    """Discover seats (no seats file, nothing to resume) and write them to the seats file
    `seats_out_path(out)`; or fill unknown face widths of given seats from sampled frames.
    Fewer than 2 discovered seats stop the run here (SeatsError naming the file written)."""
    complete = seats is not None and seats.face_widths_rad and all(
        w is not None for w in seats.face_widths_rad)
    if complete:
        return seats
    total = video.declared if video.declared > 0 else cfg.discover_frames
    frames = sample_frames(cfg.video, total, cfg.discover_frames)
    if seats is not None:
        seats = seat_discovery.calibrate_face_widths(seats, frames, detector,
                                                math.radians(cfg.seat_fov_deg))
        logging.info("face widths (deg) from %d sampled frames: %s", len(frames),
                     [None if w is None else round(math.degrees(w), 1)
                      for w in seats.face_widths_rad])
        seats_lib.check_separation(seats, f"the seats file '{cfg.seats}' (with the face widths "
                                          "measured in the video)",
                                   math.radians(cfg.seat_fov_deg))
        return seats
    logging.info("discovering seats from %d sampled frames", len(frames))
    seats, found = seat_discovery.discover_seats(frames, detector, facilitator=0,
                                            facilitator_type=cfg.facilitator_type)
    path = seats_out_path(cfg.out)
    seats_lib.save_seats_json(seats, path, coverage=[f.coverage for f in found])
    logging.info("found %d seat(s) in %d sampled frames, written to %s (edit it and pass "
                 "--seats=%s to override):\n%s", seats.num, len(frames), path, path,
                 seat_discovery.describe(found))
    if seats.num < MIN_PEOPLE:
        where = ", ".join(f"azimuth {math.degrees(f.theta):.1f}°" for f in found)
        raise seats_lib.SeatsError(
            f"seat discovery found {seats.num} seat(s) ({where}) in {len(frames)} sampled "
            f"frames of --video '{cfg.video}'; a gaze table needs at least {MIN_PEOPLE}: add the "
            f"missing seats to {path} and pass --seats={path}")
    if not 0 <= cfg.facilitator_seat < seats.num:
        raise seats_lib.SeatsError(
            f"--facilitator_seat {cfg.facilitator_seat} is not one of the {seats.num} "
            f"discovered seats (0..{seats.num - 1}, listed in {path})")
    seats = dataclasses.replace(seats, facilitator=cfg.facilitator_seat)
    seats_lib.save_seats_json(seats, path, coverage=[f.coverage for f in found])
    return seats


def _write_manifest(cfg: PipelineConfig, parts: Path, seats, tag: str, saved) -> None:
    """Refuse existing parts made with other settings; else (re)write the manifest."""
    manifest = _manifest(cfg, seats, tag)
    if saved is not None and saved != manifest:
        diff = sorted(k for k in manifest if saved.get(k) != manifest[k])
        raise VideoError(
            f"{parts}: existing partial results were made with different settings ({diff}); "
            f"delete {parts} or choose another --out")
    parts.mkdir(parents=True, exist_ok=True)
    if saved != manifest:  # an unchanged manifest stays as it was (resumes touch nothing)
        atomic_write(str(parts / "manifest.json"),
                     lambda f: f.write(json.dumps(manifest, indent=2)))
    logging.info("seats (deg): %s; facilitator = %d",
                 [round(math.degrees(a), 1) for a in seats.azimuths_rad], seats.facilitator)


@dataclasses.dataclass
class LoopResult:
    """What the resumable frame loop did: chunks seen, skipped (part existed) and written,
    lines of a chunk cut short by --max_frames, frames processed / decoded."""

    chunks: int = 0
    skipped: list = dataclasses.field(default_factory=list)
    written: list = dataclasses.field(default_factory=list)
    partial_lines: list = dataclasses.field(default_factory=list)
    frames_processed: int = 0
    frames_decoded: int = 0


def _frame_limit(cfg: PipelineConfig) -> int:
    return cfg.max_frames if cfg.max_frames is not None else (1 << 62)


def _process_chunks(cfg: PipelineConfig, video: Video, proc: SeatProcessor,
                    estimator) -> LoopResult:
    """The resumable loop: per chunk of `chunk_frames` frame indices, skip it when its part
    exists, else `read_chunk` (detect faces on every stride-th frame, estimate gaze for all
    faces of the chunk in one estimator call, write the part atomically)."""
    from tqdm import tqdm

    limit = _frame_limit(cfg)
    total = min(video.declared if video.declared > 0 else limit, limit)
    bar = tqdm(total=None if total >= (1 << 62) else total, unit="frame",
               disable=not cfg.progress, dynamic_ncols=True)
    res, frame_idx, eof = LoopResult(), 0, False
    while not eof and frame_idx < limit:
        chunk = res.chunks
        end = (chunk + 1) * cfg.chunk_frames
        res.chunks += 1
        if part_path(cfg.out, chunk).exists():
            while frame_idx < end:
                if not video.cap.grab():
                    eof = True
                    break
                frame_idx += 1
                bar.update(1)
            res.skipped.append(chunk)
            continue
        read = read_chunk(cfg, video.cap, proc, estimator, chunk, bar.update)
        frame_idx, eof = read.frame_idx, read.eof
        res.frames_processed += read.processed
        if read.written:
            res.written.append(chunk)
        elif not read.finished:
            res.partial_lines = read.lines  # cut by --max_frames: not a finished part
    bar.close()
    res.frames_decoded = frame_idx
    return res


@dataclasses.dataclass(frozen=True)
class ChunkRead:
    """What `read_chunk` did: the chunk's part lines, the frame index after it, whether a read
    failed (end of the video), frames processed (every stride-th), whether the chunk is
    finished (its end or the video's end reached, not cut by --max_frames) and whether its
    part was written (a finished chunk that decoded at least one frame)."""

    lines: list
    frame_idx: int
    eof: bool
    processed: int
    finished: bool
    written: bool


def read_chunk(cfg: PipelineConfig, cap, proc: SeatProcessor, estimator, chunk: int,
               on_frame=None) -> ChunkRead:
    """Chunk `chunk` (video frames [chunk * chunk_frames, (chunk + 1) * chunk_frames), below
    --max_frames) from `cap`, which must stand at its first frame: fresh tracks, faces on every
    stride-th frame, gaze for all faces of the chunk in one estimator call; a finished chunk's
    part is written atomically. `on_frame(1)` is called per decoded frame (a progress bar)."""
    start, end = chunk * cfg.chunk_frames, (chunk + 1) * cfg.chunk_frames
    limit = _frame_limit(cfg)
    proc.reset()
    ids, dets, frame_idx, eof = [], [], start, False
    while frame_idx < min(end, limit):
        ok, frame = cap.read()
        if not ok:
            eof = True
            break
        if frame_idx % cfg.stride == 0:
            ids.append(frame_idx)
            dets.append(proc.detect(frame))
        frame_idx += 1
        if on_frame is not None:
            on_frame(1)
    lines = _chunk_rows(ids, dets, proc.seats.num, estimator)
    finished = frame_idx >= end or eof
    written = finished and bool(ids or start < frame_idx)
    if written:
        write_part(part_path(cfg.out, chunk), lines)
    return ChunkRead(lines, frame_idx, eof, len(ids), finished, written)


def _decoded_counts(cfg: PipelineConfig, video: Video, decoded: int) -> dict:
    """Declared vs decoded frame counts for the sidecar; warns when the video is short."""
    n, limit = video.declared, _frame_limit(cfg)
    if n > 0 and decoded < min(n, limit):
        logging.warning(
            "--video '%s' declares %d frames but only %d could be decoded (truncated or damaged "
            "file?): the table covers video frames 0..%d only", cfg.video, n, decoded,
            decoded - 1)
    return {"frames_declared": n if n > 0 else None, "frames_decoded": decoded}


def _collect_lines(cfg: PipelineConfig, loop: LoopResult) -> list[str]:
    """Every finished part below the frame limit, in chunk order, plus a partial tail."""
    limit, lines = _frame_limit(cfg), []
    for c in range(loop.chunks):
        p = part_path(cfg.out, c)
        if p.exists():
            lines += [ln for ln in read_part(p) if int(ln.split(",", 1)[0]) < limit]
    return lines + loop.partial_lines


def _contact_sheets(cfg: PipelineConfig, table, proc: SeatProcessor) -> list[str]:
    from data_prep.video import contact

    paths = contact.write_contact_sheets(cfg.video, table, proc.views, cfg.stride,
                                         contact_dir(cfg.out))
    logging.info("contact sheets: %s", ", ".join(paths))
    return paths


def _report(cfg, seats, table, loop: LoopResult, frames: dict, rows: int,
            gaze_available: bool, t_start: float, sheets: list) -> dict:
    """Log the coverage per person and return the run's summary."""
    coverage = {s: table.extra["coverage"][str(s)] for s in range(seats.num)}
    elapsed = time.time() - t_start
    meta_file = gaze_table.meta_path(cfg.out)
    logging.info("wrote %s (%d rows) and %s in %.1f s", cfg.out, rows, meta_file, elapsed)
    for s in range(seats.num):
        logging.info("coverage person %d (%s, az %.1f°): %.1f%% of %d frames", s, seats.role(s),
                     math.degrees(seats.azimuths_rad[s]), 100 * coverage[s], table.num_frames)
    episodes = _episode_counts(table) if gaze_available else None
    if not gaze_available:
        logging.warning(WEIGHTS_HINT)
    return {"out": cfg.out, "meta": str(meta_file), "rows": rows, "episodes": episodes,
            "frames_in_table": table.num_frames, "frames_processed": loop.frames_processed,
            "chunks_written": loop.written, "chunks_skipped": loop.skipped,
            "coverage": coverage, "seats": seats, "seconds": elapsed,
            "contact_sheets": sheets, **frames}


def _episode_counts(table) -> dict:
    """Episodes (the gaze task's defaults) the table yields under both rules, logged so a
    recording's usable data is known at once; see data_prep.gaze.windows."""
    from data_prep.gaze.windows import make_episodes

    out = {}
    for name, strict in (("paper", True), ("lenient", False)):
        _, c = make_episodes(table, require_participants=strict)
        out[name] = c
    logging.info("episodes: %d of %d candidates with the paper rule (everyone valid), %d with "
                 "the lenient one (make_episodes(..., require_participants=False): only the "
                 "facilitator's gaze must be valid)", out["paper"]["kept"],
                 out["paper"]["candidates"], out["lenient"]["kept"])
    return out
