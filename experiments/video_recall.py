"""Seat discovery and face recall of the video pipeline on synthetic 360° videos built from real
photos (data_prep.video.scenes: the skimage astronaut and LFW faces, four people, one on the
±180° seam, faces swaying ±0.7 face widths and ±2° in elevation), for several face widths and
backgrounds. Detection only (no gaze weights needed).

  python -m experiments.video_recall [--width=1920 --frames=30 --face_deg=6,9,20 \
      --backgrounds=plain,brick,grass,gravel --discover_frames=8]

Per video: seats found (4 expected), the largest angle between a person's mean face direction
over the sampled frames and its seat, the smallest per-person recall (frames where the picked
face lies within half a face width of the true face centre / frames with the face) and the
largest fraction of wrong picks, and the pipeline's frames/s. Prints a markdown table (the one
in docs/video.md) and writes JSON to --out.
"""
from __future__ import annotations

import os
import tempfile
import time

import numpy as np
from absl import flags, logging

from data_prep.gaze import table as gaze_table
from data_prep.video import pipeline, scenes
from ibc_jax import cli
from ibc_jax.io import atomic_json

FLAGS = flags.FLAGS


def define_flags():
    flags.DEFINE_integer("width", 1920, "Equirect width (height = width / 2).")
    flags.DEFINE_integer("frames", 30, "Frames per video.")
    flags.DEFINE_list("face_deg", ["6", "9", "20"], "Face widths (degrees).")
    flags.DEFINE_list("backgrounds", ["plain", "brick", "grass", "gravel"], "Backgrounds.")
    flags.DEFINE_integer("discover_frames", 8, "Frames sampled for seat discovery.")
    flags.DEFINE_string("out", "experiments/results/video_recall.json", "JSON output path.")


def evaluate(face_deg: float, background: str, width: int, frames: int, discover: int,
             workdir: str) -> dict:
    """Build one video, run the pipeline (seats discovered), score it against the truth."""
    sc = scenes.table_scene(face_deg, background, width=width, frames=frames)
    video = sc.write(os.path.join(workdir, f"v_{face_deg}_{background}.avi"))
    out = os.path.join(workdir, f"g_{face_deg}_{background}.csv")
    t = time.perf_counter()
    pipeline.run(pipeline.PipelineConfig(video=video, out=out, progress=False,
                                         discover_frames=discover, facilitator_type="teacher"))
    seconds = time.perf_counter() - t
    table = gaze_table.read_table(out)
    s = scenes.score_table(sc, table, scenes.sample_indices(frames, discover))
    return {"face_deg": face_deg, "background": background, "width": width, "frames": frames,
            "seats": s.num_seats, "exact": s.exact,
            "max_seat_error_deg": float(np.nanmax(s.seat_error_deg)) if s.exact else None,
            "min_recall": float(s.recall.min()), "max_wrong": float(s.wrong.max()),
            "recall": s.recall.tolist(), "fps": frames / seconds, "seconds": seconds}


def main(argv):
    del argv
    logging.set_verbosity(logging.ERROR)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for fd in (float(x) for x in FLAGS.face_deg):
            for bg in FLAGS.backgrounds:
                r = evaluate(fd, bg, FLAGS.width, FLAGS.frames, FLAGS.discover_frames, d)
                rows.append(r)
                print(f"{fd:g}° {bg}: {r['seats']} seats, error "
                      f"{r['max_seat_error_deg'] if r['exact'] else 'n/a'}, recall "
                      f"{r['min_recall']:.0%}, wrong {r['max_wrong']:.0%}, {r['fps']:.2f} fps",
                      flush=True)
    print(f"\n{FLAGS.width}x{FLAGS.width // 2}, {FLAGS.frames} frames, 4 people (one on the "
          f"seam), {FLAGS.discover_frames} frames sampled for discovery\n")
    print("| face width | background | seats found (4) | max seat error | min recall | "
          "max wrong picks | frames/s |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for r in rows:
        err = f"{r['max_seat_error_deg']:.2f}°" if r["exact"] else "—"
        print(f"| {r['face_deg']:g}° | {r['background']} | {r['seats']} | {err} | "
              f"{r['min_recall']:.0%} | {r['max_wrong']:.0%} | {r['fps']:.2f} |")
    atomic_json(FLAGS.out, {"rows": rows, "cpu_count": os.cpu_count()})
    print(f"\nwrote {FLAGS.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
