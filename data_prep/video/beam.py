"""360° videos -> gaze tables as an Apache Beam pipeline: chunks of frames spread over workers.

The script is `data_prep.video.beam_cli`:

  python -m data_prep.video.beam_cli --videos='recordings/*.mp4' --out_dir=data/gaze/corpus \
      --weights=L2CSNet_gaze360.pkl [--seats_dir=seats/] [the flags of data_prep.video.cli] \
      -- --direct_running_mode=multi_processing --direct_num_workers=2   # or --runner=...

The same work as `data_prep.video.cli` on each video (`pipeline.prepare`, `pipeline.read_chunk`,
`pipeline.finish`: one code path, so both write the same tables), laid out as a Beam graph:

  videos --Reshuffle--> PlanVideo --(chunks to do)--Reshuffle--> ProcessChunk --+
     (settings checked, seats from the seats file,       (one chunk of `chunk_frames`  |
      the parts' manifest or discovery, the frames        frames: seek, detect, L2CS, |
      counted; a finished table is skipped)               part written atomically)    |
                                                                                      v
                                              CoGroupByKey(video) --> MergeTable --> summary

Each video's table is `<out_dir>/<video stem>.csv` (+ `.meta.json`), its parts and manifest in
`<out_dir>/<stem>.csv.parts/` as the CLI writes them, so a run that is killed resumes: a table
whose parts folder records it as merged (`pipeline.table_done`) is not touched, a chunk whose part
exists is not recomputed, and parts made with other settings are refused. Parts of the CLI and of
this pipeline are interchangeable. A worker loads the L2CS weights and makes the face detector
once (`DoFn.setup`), and asks JAX for `--cpu_devices` CPU devices (default 1: one worker per
core; JAX uses an accelerator instead when it sees one). A video whose input is bad (a
`UserError`: unreadable file, too few seats found, ...) is reported in the summary and the exit
code; the other videos go on. `<out_dir>/beam_summary.json` lists every video's outcome.
Apache Beam is an optional extra (`pip install -e ".[beam]"`).

Beam options after `--` choose the runner: the DirectRunner on this machine
(`--direct_running_mode=multi_processing --direct_num_workers=N`), or Flink / Spark / Dataflow
(`--runner=FlinkRunner --flink_master=host:8081 --environment_type=PROCESS ...`; docs/scale.md).
Videos, weights and `--out_dir` must then be paths every worker can read and write (a shared
file system): OpenCV reads local files only.
"""
from __future__ import annotations

import dataclasses
import glob
import json
import os
import time

import apache_beam as beam

from data_prep.video import decode, parts, pipeline, seat_processor
from data_prep.video import seats as seats_lib
from ibc_jax import devices
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json

SUMMARY = "beam_summary.json"


@dataclasses.dataclass(frozen=True)
class WorkerSettings:
    """Per worker process: CPU devices JAX is asked for before its first operation
    (`ibc_jax.devices.use_cpu_cores_as_devices`; 0 = one per usable core), and whether a chunk
    is reached by seeking (`decode.open_at`; else by decoding the frames before it)."""

    cpu_devices: int = 1
    seek: bool = True


@dataclasses.dataclass(frozen=True)
class VideoPlan:
    """One video, planned: its settings, the final seats and estimator tag, the video's frame
    rate (Hz), declared frame count (-1 unknown) and size (px); the frames that decode below
    --max_frames (`frames`), the chunks they make (`num_chunks`), those whose part existed
    (`existing`), whether the table is already finished (`done`), or the one-line `error`."""

    cfg: pipeline.PipelineConfig
    seats: seats_lib.Seats | None = None
    tag: str = ""
    fps: float = 0.0
    declared: int = -1
    width: int = 0
    height: int = 0
    frames: int = 0
    num_chunks: int = 0
    existing: tuple = ()
    done: bool = False
    error: str | None = None

    def video(self) -> pipeline.Video:
        return pipeline.Video(self.cfg.video, None, self.fps, self.declared, self.width,
                              self.height)

    def todo(self) -> list[int]:
        if self.done or self.error:
            return []
        return [c for c in range(self.num_chunks) if c not in self.existing]


@dataclasses.dataclass(frozen=True)
class ChunkOutcome:
    """A processed chunk: whether its part was written, the lines of a chunk cut by
    --max_frames (not a part), frames processed, seconds, or the one-line `error`."""

    chunk: int
    written: bool = False
    partial_lines: tuple = ()
    processed: int = 0
    seconds: float = 0.0
    error: str | None = None


def _use_devices(settings: WorkerSettings) -> None:
    devices.use_cpu_cores_as_devices(settings.cpu_devices, "--cpu_devices")


class PlanVideo(beam.DoFn):
    """(key, PipelineConfig) -> (key, VideoPlan): `pipeline.prepare` (seats, manifest), then
    either `done` (`pipeline.table_done`) or the frames counted and the chunks listed."""

    def __init__(self, settings: WorkerSettings):
        self.settings = settings

    def setup(self):
        _use_devices(self.settings)
        self.detectors = {}

    def process(self, element):
        key, cfg = element
        try:
            yield key, self._plan(cfg)
        except UserError as e:
            yield key, VideoPlan(cfg, error=str(e))

    def _plan(self, cfg: pipeline.PipelineConfig) -> VideoPlan:
        from data_prep.video import faces

        cfg.validate()
        video = pipeline.Video(cfg.video, *decode.open_video(cfg.video))
        try:
            kind = (cfg.detector, cfg.yunet_model)
            if kind not in self.detectors:
                self.detectors[kind] = faces.make_detector(*kind)
            tag = pipeline.estimator_tag(cfg)
            seats = pipeline.prepare(cfg, video, self.detectors[kind], tag)
        finally:
            video.cap.release()
        base = dict(cfg=cfg, seats=seats, tag=tag, fps=video.fps, declared=video.declared,
                    width=video.width, height=video.height)
        if pipeline.table_done(cfg):
            return VideoPlan(**base, done=True)
        limit = cfg.max_frames if cfg.max_frames is not None else (1 << 62)
        frames, _ = decode.count_frames(cfg.video, limit)
        num_chunks = -(-frames // cfg.chunk_frames)
        existing = tuple(c for c in range(num_chunks)
                         if parts.part_path(cfg.out, c).exists())
        return VideoPlan(**base, frames=frames, num_chunks=num_chunks, existing=existing)


class ProcessChunk(beam.DoFn):
    """(key, VideoPlan, chunk) -> (key, ChunkOutcome): the chunk's frames read from its first
    one on (`decode.open_at`), then `pipeline.read_chunk` (its part written atomically).
    The estimator (L2CS weights, folded) and the detector are made once per worker."""

    def __init__(self, base: pipeline.PipelineConfig, settings: WorkerSettings):
        self.base, self.settings = base, settings

    def setup(self):
        from data_prep.video import faces

        _use_devices(self.settings)
        self.estimator = pipeline.build_estimator(self.base)
        self.detector = faces.make_detector(self.base.detector, self.base.yunet_model)
        self.proc_key, self.proc = None, None

    def process(self, element):
        key, plan, chunk = element
        t0 = time.time()
        try:
            processed, written, partial = self._chunk(key, plan, chunk)
        except UserError as e:
            yield key, ChunkOutcome(chunk, error=str(e))
            return
        yield key, ChunkOutcome(chunk, written, partial, processed, time.time() - t0)

    def _chunk(self, key, plan: VideoPlan, chunk: int):
        cfg = plan.cfg
        if self.proc_key != key:  # crop tables of the last video's seats, reused
            self.proc = seat_processor.SeatProcessor(plan.seats, plan.width, plan.height,
                                               self.detector, cfg.seat_fov_deg,
                                               cfg.face_margin, cfg.face_size, source=cfg.video)
            self.proc_key = key
        start = chunk * cfg.chunk_frames
        cap = decode.open_at(cfg.video, start, self.settings.seek)
        try:
            read = pipeline.read_chunk(cfg, cap, self.proc, self.estimator, chunk)
        finally:
            cap.release()
        expected = min((chunk + 1) * cfg.chunk_frames, plan.frames)
        if read.frame_idx < expected:
            raise decode.VideoError(
                f"--video '{cfg.video}': frames {read.frame_idx}..{expected - 1} decoded when "
                f"counted but not from frame {start} on; rerun with --noseek")
        return read.processed, read.written, tuple(() if read.finished else read.lines)


class MergeTable(beam.DoFn):
    """(key, {'plan': [VideoPlan], 'chunks': [ChunkOutcome...]}) -> the video's summary (dict):
    `pipeline.finish` (parts merged, table and sidecar written atomically), or the table left as
    it was (`done`), or the first error."""

    def __init__(self, settings: WorkerSettings):
        self.settings = settings

    def setup(self):
        _use_devices(self.settings)

    def process(self, element):
        key, groups = element
        (plan,), outcomes = groups["plan"], sorted(groups["chunks"], key=lambda o: o.chunk)
        row = {"key": key, "video": plan.cfg.video, "out": plan.cfg.out,
               "chunks_skipped": list(plan.existing), "chunks_written": [],
               "compute_s": round(sum(o.seconds for o in outcomes), 3)}
        error = plan.error or next((o.error for o in outcomes if o.error), None)
        if error:
            yield {**row, "status": "failed", "error": error}
            return
        if plan.done:
            yield {**row, "status": "done", "chunks_skipped": []}
            return
        loop = pipeline.LoopResult(
            chunks=plan.num_chunks, skipped=list(plan.existing),
            written=[o.chunk for o in outcomes if o.written],
            partial_lines=[ln for o in outcomes for ln in o.partial_lines],
            frames_processed=sum(o.processed for o in outcomes), frames_decoded=plan.frames)
        try:
            s = pipeline.finish(plan.cfg, plan.video(), plan.seats, plan.tag,
                                plan.cfg.weights is not None, loop, time.time())
        except UserError as e:
            yield {**row, "status": "failed", "error": str(e)}
            return
        yield {**row, "status": "written", "chunks_written": loop.written, "rows": s["rows"],
               "frames_in_table": s["frames_in_table"],
               "coverage": {str(k): v for k, v in s["coverage"].items()}}


def _write_summary(rows, path: str) -> None:
    atomic_json(path, sorted(rows, key=lambda r: r["key"]))


def _todo(element):
    key, plan = element
    return [(key, plan, c) for c in plan.todo()]


def build_pipeline(p, configs: dict, base: pipeline.PipelineConfig, settings: WorkerSettings,
                   summary_path: str):
    """Adds the graph to pipeline `p`: `configs` {key: PipelineConfig of one video}, `base`
    (the settings every worker's estimator is built from), the summary written to
    `summary_path` (JSON list, one row per video)."""
    jobs = p | "Videos" >> beam.Create(sorted(configs.items())) | "SpreadVideos" >> beam.Reshuffle()
    plans = jobs | "Plan" >> beam.ParDo(PlanVideo(settings))
    outcomes = (plans | "Chunks" >> beam.FlatMap(_todo)
                | "SpreadChunks" >> beam.Reshuffle()
                | "Process" >> beam.ParDo(ProcessChunk(base, settings)))
    return ({"plan": plans, "chunks": outcomes} | "ByVideo" >> beam.CoGroupByKey()
            | "Merge" >> beam.ParDo(MergeTable(settings))
            | "All" >> beam.combiners.ToList()
            | "Summary" >> beam.Map(_write_summary, summary_path))


def video_configs(patterns: list[str], out_dir: str, base: pipeline.PipelineConfig,
                  seats_dir: str | None = None) -> dict:
    """{video stem: PipelineConfig} for the videos matching `patterns` (globs; a plain path
    counts as one), each writing `<out_dir>/<stem>.csv`, with `<seats_dir>/<stem>.seats.json`
    as its seats file where that exists. UserError when nothing matches, a pattern matches
    nothing, or two videos share a stem."""
    paths, by_stem = [], {}
    for pattern in patterns:
        found = sorted(p for p in glob.glob(pattern) if os.path.isfile(p))
        if not found:
            raise UserError(f"--videos: {pattern!r} matches no file")
        paths += [p for p in found if p not in paths]
    configs = {}
    for path in paths:
        stem = os.path.splitext(os.path.basename(path))[0]
        if stem in by_stem:
            raise UserError(f"--videos: {by_stem[stem]!r} and {path!r} would both write "
                            f"{os.path.join(out_dir, stem + '.csv')}: rename one")
        by_stem[stem] = path
        seats = os.path.join(seats_dir, f"{stem}.seats.json") if seats_dir else None
        configs[stem] = dataclasses.replace(
            base, video=path, out=os.path.join(out_dir, f"{stem}.csv"),
            seats=seats if seats and os.path.isfile(seats) else None, progress=False)
    return configs


def run(configs: dict, base: pipeline.PipelineConfig, settings: WorkerSettings,
        beam_args: list[str], out_dir: str) -> list[dict]:
    """Runs the pipeline to the end with `beam_args` (Beam's own command-line options); returns
    the summary rows (also in `<out_dir>/beam_summary.json`)."""
    from apache_beam.options.pipeline_options import PipelineOptions

    os.makedirs(out_dir, exist_ok=True)
    summary_path = os.path.join(out_dir, SUMMARY)
    if os.path.exists(summary_path):
        os.remove(summary_path)
    with beam.Pipeline(options=PipelineOptions(beam_args)) as p:
        build_pipeline(p, configs, base, settings, summary_path)
    with open(summary_path) as f:
        return json.load(f)
