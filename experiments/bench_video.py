"""Benchmark of the 360° video -> gaze table pipeline on this machine (CPU unless JAX sees an
accelerator).

Synthesises short equirect videos (default 3840x1920, 20 frames, mp4v) with 4 and 6 real faces
(skimage astronaut rendered by inverse gnomonic projection), then measures frames/s for
  decode      cv2.VideoCapture.read only
  detect      decode + per-seat crops + Haar detection + face crops
  full        pipeline.run with a random-weight full-size L2CS (ResNet-50, 448x448), JIT
              compiled beforehand (compile time reported separately)
Writes a table to stdout and JSON to --out.

  python -m experiments.bench_video [--frames=20 --full_frames=10 --people=4,6]
"""
from __future__ import annotations

import math
import os
import platform
import tempfile
import time

import cv2
import jax
import numpy as np
from absl import flags

from data_prep.video import equirect, faces, l2cs, pipeline
from data_prep.video import seats as seats_lib
from ibc_jax import cli
from ibc_jax.io import atomic_json

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_integer("width", 3840, "Equirect width (height = width / 2).")
    flags.DEFINE_integer("frames", 20, "Frames in each synthetic video (decode/detect timing).")
    flags.DEFINE_integer("full_frames", 10, "Frames run through the full pipeline.")
    flags.DEFINE_list("people", ["4", "6"], "Numbers of people to benchmark.")
    flags.DEFINE_integer("batch_size", 8, "L2CS batch size.")
    flags.DEFINE_string("out", "experiments/results/bench_video.json", "JSON output path.")


def _face_patch():
    from skimage import data

    rgb = np.ascontiguousarray(data.astronaut()[14:214, 125:325])
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)


def synth_video(path, width, n_frames, azimuths_deg, seed=0):
    h = width // 2
    rng = np.random.default_rng(seed)
    vs, us = np.mgrid[0:h, 0:width]
    th, ph = equirect.pixel_to_angles(us, vs, width, h)
    base = 110 + 30 * np.sin(3 * th) + 40 * ph
    frame = np.clip(np.stack([base, base * 0.9 + 10, base * 0.8 + 20], -1), 0, 255).astype(np.uint8)
    patch = _face_patch()
    for a in azimuths_deg:
        frame = equirect.paste_perspective(frame, patch, math.radians(a), 0.0, math.radians(40))
    noise = [rng.integers(-6, 7, frame.shape, dtype=np.int16) for _ in range(3)]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (width, h))
    if not vw.isOpened():
        raise RuntimeError(f"cannot write {path}")
    for i in range(n_frames):
        vw.write(np.clip(frame.astype(np.int16) + noise[i % 3], 0, 255).astype(np.uint8))
    vw.release()


def bench_decode(path):
    cap = cv2.VideoCapture(str(path))
    n, t = 0, time.perf_counter()
    while cap.read()[0]:
        n += 1
    dt = time.perf_counter() - t
    cap.release()
    return n / dt, n


def bench_detect(path, seats, width):
    cap = cv2.VideoCapture(str(path))
    proc = pipeline.SeatProcessor(seats, width, width // 2, faces.HaarDetector(), 75.0, 1.3, 224)
    n, found, t = 0, 0, time.perf_counter()
    while True:
        ok, fr = cap.read()
        if not ok:
            break
        found += sum(d is not None for d in proc.detect(fr))
        n += 1
    dt = time.perf_counter() - t
    cap.release()
    return n / dt, found / max(1, n * seats.num)


def main(argv):
    del argv
    width = FLAGS.width
    arch = l2cs.L2CSArch.full()
    t = time.perf_counter()
    variables = l2cs.init_variables(arch, jax.random.PRNGKey(0))
    est = l2cs.GazeEstimator(arch, variables, l2cs.GAZE360, FLAGS.batch_size)
    dummy = [np.zeros((224, 224, 3), np.uint8)] * FLAGS.batch_size
    est(dummy)
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    est(dummy)
    per_face_s = (time.perf_counter() - t) / FLAGS.batch_size
    results = {"device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
               "machine": platform.processor() or platform.machine(),
               "width": width, "height": width // 2, "l2cs": "ResNet-50 448x448, random weights",
               "l2cs_batch": FLAGS.batch_size, "l2cs_init_compile_s": compile_s,
               "l2cs_s_per_face": per_face_s, "cases": []}
    with tempfile.TemporaryDirectory() as d:
        for p in (int(x) for x in FLAGS.people):
            az = [-180 + 360 * k / p + 15 for k in range(p)]
            video = os.path.join(d, f"bench_{p}.mp4")
            synth_video(video, width, FLAGS.frames, az)
            s = seats_lib.Seats(tuple(math.radians(a) for a in az), (0.0,) * p)
            seats_json = os.path.join(d, f"seats_{p}.json")
            seats_lib.save_seats_json(s, seats_json)
            dec_fps, _ = bench_decode(video)
            det_fps, det_rate = bench_detect(video, s, width)
            cfg = pipeline.PipelineConfig(video=video, out=os.path.join(d, f"g{p}.csv"),
                                          seats=seats_json, max_frames=FLAGS.full_frames,
                                          chunk_frames=FLAGS.full_frames, progress=False,
                                          facilitator_type="teacher",
                                          batch_size=FLAGS.batch_size)
            t = time.perf_counter()
            summ = pipeline.run(cfg, gaze_estimator=est)
            full_s = time.perf_counter() - t
            case = {"people": p, "frames": FLAGS.frames, "decode_fps": dec_fps,
                    "decode_detect_fps": det_fps, "detection_rate": det_rate,
                    "full_frames": summ["frames_in_table"],
                    "full_fps": summ["frames_in_table"] / full_s,
                    "full_coverage_mean": float(np.mean(list(summ["coverage"].values())))}
            results["cases"].append(case)
            print(f"people={p}: decode {dec_fps:.2f} fps, +detect {det_fps:.2f} fps "
                  f"(faces found {det_rate:.0%}), full {case['full_fps']:.3f} fps", flush=True)
    print(f"\n{width}x{width // 2}, {results['device']}, {os.cpu_count()} CPUs; L2CS compile "
          f"{compile_s:.1f} s, {per_face_s:.3f} s/face (batch {FLAGS.batch_size})")
    print(f"{'people':>6} | {'decode fps':>10} | {'+detect fps':>11} | {'full fps':>8} | found")
    for c in results["cases"]:
        print(f"{c['people']:>6} | {c['decode_fps']:>10.2f} | {c['decode_detect_fps']:>11.2f} | "
              f"{c['full_fps']:>8.3f} | {c['detection_rate']:.0%}")
    atomic_json(FLAGS.out, results)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
