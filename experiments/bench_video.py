"""Benchmark of the 360° video -> gaze table pipeline on this machine (CPU unless JAX sees an
accelerator), with a roofline figure for the L2CS forward.

  python -m experiments.bench_video [--width=1920 --frames=16 --people=4,6 --batch_size=8]
  python -m experiments.bench_video --roofline_only   # the L2CS roofline alone (~1 min)

Measures (best of `--repeats` timings, so other jobs on a shared machine disturb less):
  matmul      a dense f32 (2048 x 2048) @ (2048 x 2048) jnp.dot, jitted: this machine's
              achievable f32 rate (GFLOP/s), timed alternately with the L2CS forward in
              `--roofline_rounds` rounds (best of each kept)
  l2cs        the jitted L2CS forward as the estimator runs it (ResNet-50, 448 x 448, random
              weights of the real size, BatchNorm folded, the faces split over the CPU cores
              as devices, `--cpu_devices`) on a batch of `--batch_size` faces:
              seconds per face and GFLOP/s, where the FLOPs are XLA's count for the plain
              reference forward (`l2cs.L2CS`, lowered `cost_analysis`), and that rate as a
              fraction of the matmul rate
  decode      cv2.VideoCapture.read only (frames/s)
  detect      decode + seat crops + detection + tracking + face crops (frames/s)
  full        pipeline.run with that L2CS (faces of a chunk batched into one call), compared
              with the L2CS time alone for as many faces (the estimator on that many crops,
              timed right after each run), alternately for `--pipeline_rounds` rounds (a fresh
              output each, nothing resumed), best of each kept: the ratio of the two bests is
              the pipeline's overhead factor (each round's own ratio is in the JSON)
on synthetic 1920 x 960 videos built from real photos (data_prep.video.scenes: four or six
people, 9° faces, swaying, one on the ±180° seam). Prints a table; JSON to --out.
"""
from __future__ import annotations

import math
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import flags, logging
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from data_prep.video import faces, l2cs, pipeline, scenes, seat_processor
from data_prep.video import seats as seats_lib
from ibc_jax import cli, devices
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json

FLAGS = flags.FLAGS


def define_flags():
    flags.DEFINE_integer("width", 1920, "Equirect width (height = width / 2).")
    flags.DEFINE_integer("frames", 16, "Frames in each synthetic video (all go through the "
                         "full pipeline).")
    flags.DEFINE_list("people", ["4", "6"], "Numbers of people to benchmark.")
    flags.DEFINE_float("face_deg", 9.0, "Face width in the synthetic videos (degrees).")
    flags.DEFINE_integer("batch_size", 8, "L2CS batch size (rounded up to a multiple of the "
                         "devices).")
    flags.DEFINE_integer("cpu_devices", 0, "CPU devices the L2CS faces are split over (0: one "
                         "per usable core; 1: one device whose operations use all cores).")
    flags.DEFINE_integer("repeats", 3, "Timings per measurement (the best is kept).")
    flags.DEFINE_integer("pipeline_rounds", 3, "Alternating full-pipeline / L2CS-alone timing "
                         "rounds per case (the best of each is kept).")
    flags.DEFINE_integer("roofline_rounds", 6, "Alternating matmul / L2CS-forward timing rounds "
                         "for the roofline (the best of each is kept).")
    flags.DEFINE_bool("roofline_only", False, "Only the L2CS roofline (matmul rate and forward, "
                      "measured alternately in this process); no videos.")
    flags.DEFINE_string("out", "experiments/results/bench_video.json", "JSON output path.")


def best_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return min(ts)


def flops_of(stage) -> float:
    """XLA's FLOP count of a lowered or compiled computation."""
    ca = stage.cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return float(ca["flops"])


def reference_flops(arch: l2cs.L2CSArch, batch: int) -> float:
    """FLOPs of the plain reference forward (`l2cs.L2CS`, BatchNorm unfolded) on `batch` faces,
    as XLA counts the lowered computation: the work the rate below is credited with, whatever
    the fast path computes."""
    v = jax.eval_shape(lambda: l2cs.init_variables(arch, jax.random.PRNGKey(0)))
    x = jax.ShapeDtypeStruct((batch, arch.image_size, arch.image_size, 3), jnp.float32)
    return flops_of(jax.jit(l2cs.L2CS(arch).apply).lower(v, x))


def l2cs_roofline(est: l2cs.GazeEstimator, repeats: int) -> dict:
    """The L2CS forward (the estimator's BatchNorm-folded fast path) on one batch: FLOPs,
    s/face, GFLOP/s vs the matmul rate. The matmul and the forward are timed alternately,
    `repeats` rounds, and the best of each is kept (a shared machine disturbs both less)."""
    bs = est.batch_size
    x = jax.device_put(np.random.default_rng(1).standard_normal(
        (bs, est.arch.image_size, est.arch.image_size, 3)).astype(np.float32),
        NamedSharding(est.mesh, P(l2cs.FACES)))
    compiled = est._predict.lower(est.folded, x).compile()
    jax.block_until_ready(compiled(est.folded, x))
    flops = reference_flops(est.arch, bs)
    a = jnp.asarray(np.random.default_rng(0).standard_normal((2048, 2048)), jnp.float32)
    mm = jax.jit(lambda p, q: p @ q).lower(a, a).compile()
    jax.block_until_ready(mm(a, a))
    t_mm = t_fwd = math.inf
    for _ in range(repeats):
        t_mm = min(t_mm, best_time(lambda: mm(a, a), 3))
        t_fwd = min(t_fwd, best_time(lambda: compiled(est.folded, x), 1))
    mm_rate = 2 * 2048 ** 3 / t_mm / 1e9
    rate = flops / t_fwd / 1e9
    return {"batch": bs, "gflop_per_face": flops / bs / 1e9, "s_per_face": t_fwd / bs,
            "gflops": rate, "matmul_gflops": mm_rate, "fraction_of_matmul": rate / mm_rate,
            "rounds": repeats}


def bench_decode(path) -> float:
    import cv2

    cap = cv2.VideoCapture(str(path))
    n, t = 0, time.perf_counter()
    while cap.read()[0]:
        n += 1
    dt = time.perf_counter() - t
    cap.release()
    return n / dt


def bench_detect(path, seats, width) -> tuple[float, float]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    proc = seat_processor.SeatProcessor(seats, width, width // 2, faces.HaarDetector(), 75.0, 1.3, 224)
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


def scene(people: int, width: int, frames: int, face_deg: float) -> scenes.Scene:
    names = ["astronaut"] + [f"lfw{i}" for i in scenes.LFW_FACES]
    az = [-180 + 360 * k / people + 1 for k in range(people)]  # seat 0 at -179°: the seam
    ps = tuple(scenes.Person(names[k], az[k], 5.0 * math.sin(k), face_deg, 0.7 * face_deg, 2.0,
                             14 + 2 * k, 1.3 * k) for k in range(people))
    return scenes.Scene(width, ps, frames, "brick")


def print_roofline(results: dict) -> None:
    r = results["roofline"]
    print(f"\n{results['cpu_model']}, {results['cpu_count']} CPUs, {results['device']} "
          f"(faces split over {results['devices']} device(s)), load average "
          f"{results['load_average'][0]:.1f} (at the start)")
    print(f"dense f32 matmul (2048^3): {r['matmul_gflops']:.1f} GFLOP/s")
    print(f"L2CS forward (batch {r['batch']}, {r['gflop_per_face']:.1f} GFLOP/face): "
          f"{r['s_per_face']:.3f} s/face, {r['gflops']:.1f} GFLOP/s = "
          f"{r['fraction_of_matmul']:.0%} of the matmul rate (best of {r['rounds']} alternating "
          f"rounds); init + compile {results['l2cs_init_compile_s']:.1f} s")


def main(argv):
    del argv
    logging.set_verbosity(logging.WARNING)
    width, reps = FLAGS.width, FLAGS.repeats
    for name in ("repeats", "roofline_rounds", "pipeline_rounds", "frames"):
        if FLAGS[name].value < 1:
            raise UserError(f"--{name} must be >= 1, got {FLAGS[name].value}")
    num_devices = devices.use_cpu_cores_as_devices(FLAGS.cpu_devices, "--cpu_devices")
    arch = l2cs.L2CSArch.full()
    t = time.perf_counter()
    variables = l2cs.init_variables(arch, jax.random.PRNGKey(0))
    est = l2cs.GazeEstimator(arch, variables, l2cs.GAZE360, FLAGS.batch_size)
    est([np.zeros((224, 224, 3), np.uint8)] * FLAGS.batch_size)
    compile_s = time.perf_counter() - t
    roof = l2cs_roofline(est, FLAGS.roofline_rounds)
    results = {"device": str(jax.devices()[0]), "devices": est.mesh.size,
               "cpu_devices_asked": num_devices, "cpu_model": devices.cpu_model(),
               "cpu_count": os.cpu_count(), "load_average": os.getloadavg(),
               "width": width, "height": width // 2, "face_deg": FLAGS.face_deg,
               "l2cs": "ResNet-50 448x448, random weights", "l2cs_init_compile_s": compile_s,
               "roofline": roof, "cases": []}
    if FLAGS.roofline_only:
        print_roofline(results)
        atomic_json(FLAGS.out, results)
        print(f"wrote {FLAGS.out}")
        return
    # The estimator as the pipeline calls it (preprocessing included), per face.
    crops = [np.random.default_rng(i).integers(0, 255, (224, 224, 3), dtype=np.uint8)
             for i in range(FLAGS.batch_size)]
    results["estimator_s_per_face"] = best_time(lambda: est(crops)[0], reps) / FLAGS.batch_size
    with tempfile.TemporaryDirectory() as d:
        for p in (int(x) for x in FLAGS.people):
            sc = scene(p, width, FLAGS.frames, FLAGS.face_deg)
            video = sc.write(os.path.join(d, f"bench_{p}.avi"))
            s = seats_lib.Seats(tuple(math.radians(x.azimuth_deg) for x in sc.people),
                                tuple(math.radians(x.elevation_deg) for x in sc.people),
                                face_widths_rad=(math.radians(FLAGS.face_deg),) * p)
            seats_json = os.path.join(d, f"seats_{p}.json")
            seats_lib.save_seats_json(s, seats_json)
            dec_fps = bench_decode(video)
            det_fps, det_rate = bench_detect(video, s, width)
            full_ts, alone_ts = [], []
            for r in range(FLAGS.pipeline_rounds):
                # A fresh output each round: a finished run's parts would be resumed.
                cfg = pipeline.PipelineConfig(video=video, out=os.path.join(d, f"g{p}_{r}.csv"),
                                              seats=seats_json, chunk_frames=FLAGS.frames,
                                              progress=False, facilitator_type="teacher",
                                              batch_size=FLAGS.batch_size)
                t = time.perf_counter()
                summ = pipeline.run(cfg, gaze_estimator=est)
                full_ts.append(time.perf_counter() - t)
                n_faces = round(sum(summ["coverage"].values()) * summ["frames_in_table"])
                # The L2CS time alone for as many faces, right after (same machine state).
                t = time.perf_counter()
                est((crops * (n_faces // len(crops) + 1))[:n_faces])
                alone_ts.append(time.perf_counter() - t)
            full_s, l2cs_s = min(full_ts), min(alone_ts)
            case = {"people": p, "frames": summ["frames_in_table"], "faces": n_faces,
                    "decode_fps": dec_fps, "detect_fps": det_fps, "detection_rate": det_rate,
                    "full_s": full_s, "full_fps": summ["frames_in_table"] / full_s,
                    "l2cs_alone_s": l2cs_s, "full_over_l2cs": full_s / max(l2cs_s, 1e-9),
                    "full_s_rounds": full_ts, "l2cs_alone_s_rounds": alone_ts,
                    "full_over_l2cs_rounds": [a / max(b, 1e-9)
                                              for a, b in zip(full_ts, alone_ts, strict=True)]}
            results["cases"].append(case)
            print(f"people={p}: decode {dec_fps:.1f} fps, detect {det_fps:.2f} fps "
                  f"(faces found {det_rate:.0%}), full {case['full_fps']:.3f} fps, "
                  f"{full_s / max(l2cs_s, 1e-9):.2f}x the L2CS time alone (best of "
                  f"{len(full_ts)} alternating rounds; per round "
                  f"{', '.join(f'{x:.2f}' for x in case['full_over_l2cs_rounds'])})",
                  flush=True)
    print_roofline(results)
    print(f"with preprocessing {results['estimator_s_per_face']:.3f} s/face")
    print(f"{'people':>6} | {'decode fps':>10} | {'detect fps':>10} | {'full fps':>8} | "
          f"{'full / L2CS alone':>17} | found")
    for c in results["cases"]:
        print(f"{c['people']:>6} | {c['decode_fps']:>10.1f} | {c['detect_fps']:>10.2f} | "
              f"{c['full_fps']:>8.3f} | {c['full_over_l2cs']:>17.2f} | {c['detection_rate']:.0%}")
    atomic_json(FLAGS.out, results)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
