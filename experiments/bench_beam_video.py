"""Wall time of many videos -> gaze tables: the single-process CLI one video after another, against
the Apache Beam pipeline (`data_prep.video.beam_cli`, DirectRunner, worker processes).

  python -m experiments.bench_beam_video --weights=L2CSNet_gaze360.pkl [--videos=3 --frames=32
      --people=4 --workers=2 --chunk_frames=8]

Synthetic 1920 x 960 videos (`data_prep.video.scenes`: real photos of faces, 9° wide, brick
background, seats given), run three ways, each from a fresh output folder, in separate
processes, as a user would:

  cli      `python -m data_prep.video.cli` per video, one after the other, `--cpu_devices=0`
           (the CLI's default: the faces split over every core as JAX devices)
  cli_1    the same with `--cpu_devices=1` (one device per process)
  beam     `python -m data_prep.video.beam_cli` over all videos, `--direct_running_mode=
           multi_processing --direct_num_workers=W`, `--cpu_devices=1` per worker

Each wall time includes what a run pays once (interpreter, JAX, the L2CS compile: once per CLI
process, once per Beam worker). `beam`'s tables are checked byte-identical to `cli_1`'s (the
same device count in every process). The weights must be an L2CS checkpoint of the real size;
random weights time the same (docs/scale.md says how the committed figure was made).
JSON to --out.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time

from absl import flags

from data_prep.video import scenes
from data_prep.video import seats as seats_lib
from ibc_jax import cli
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_string("weights", None, "L2CS weights file of the real size (ResNet-50).")
    flags.DEFINE_integer("videos", 3, "Synthetic videos.")
    flags.DEFINE_integer("frames", 32, "Frames per video.")
    flags.DEFINE_integer("people", 4, "People per video.")
    flags.DEFINE_integer("workers", 2, "Beam DirectRunner worker processes.")
    flags.DEFINE_integer("chunk_frames", 8, "Frames per chunk (the Beam pipeline's element).")
    flags.DEFINE_integer("width", 1920, "Equirect width (height = width / 2).")
    flags.DEFINE_string("out", "experiments/results/bench_beam_video.json", "JSON output.")


def _scene(people: int, width: int, frames: int, seed: int) -> scenes.Scene:
    names = ["astronaut"] + [f"lfw{i}" for i in scenes.LFW_FACES]
    az = [-180 + 360 * k / people + 1 + 7 * seed for k in range(people)]
    ps = tuple(scenes.Person(names[k], az[k], 5.0 * math.sin(k), 9.0, 6.3, 2.0, 14 + 2 * k,
                             1.3 * k) for k in range(people))
    return scenes.Scene(width, ps, frames, "brick", seed=seed)


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    return {**env, "TF_CPP_MIN_LOG_LEVEL": "2"}


def _run(cmd: list[str]) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... failed:\n{r.stderr[-3000:]}")
    return time.perf_counter() - t


def main(argv):
    del argv
    if not FLAGS.weights or not os.path.isfile(FLAGS.weights):
        raise UserError(f"--weights '{FLAGS.weights}': an L2CS weights file is required")
    for name in ("videos", "frames", "people", "workers", "chunk_frames"):
        if FLAGS[name].value < 1:
            raise UserError(f"--{name} must be >= 1, got {FLAGS[name].value}")
    common = [f"--weights={FLAGS.weights}", f"--chunk_frames={FLAGS.chunk_frames}",
              "--noprogress", "--facilitator_type=teacher"]
    results = {"cpu_count": os.cpu_count(), "load_average_start": os.getloadavg(),
               "videos": FLAGS.videos, "frames": FLAGS.frames, "people": FLAGS.people,
               "width": FLAGS.width, "workers": FLAGS.workers, "chunk_frames": FLAGS.chunk_frames}
    with tempfile.TemporaryDirectory() as d:
        videos = []
        os.makedirs(os.path.join(d, "seats"))
        for v in range(FLAGS.videos):
            sc = _scene(FLAGS.people, FLAGS.width, FLAGS.frames, v)
            videos.append(sc.write(os.path.join(d, f"session{v}.avi")))
            seats_lib.save_seats_json(seats_lib.Seats(
                tuple(math.radians(p.azimuth_deg) for p in sc.people),
                tuple(math.radians(p.elevation_deg) for p in sc.people),
                face_widths_rad=(math.radians(9.0),) * FLAGS.people),
                os.path.join(d, "seats", f"session{v}.seats.json"))
        times = {}
        for name, devices in (("cli", 0), ("cli_1", 1)):
            out = os.path.join(d, name)
            times[name] = sum(_run([
                sys.executable, "-m", "data_prep.video.cli", f"--video={video}",
                f"--out={os.path.join(out, os.path.basename(video)[:-4])}.csv",
                f"--seats={os.path.join(d, 'seats', os.path.basename(video)[:-4])}.seats.json",
                f"--cpu_devices={devices}", *common]) for video in videos)
            print(f"{name}: {times[name]:.1f} s", flush=True)
        times["beam"] = _run([
            sys.executable, "-m", "data_prep.video.beam_cli",
            f"--videos={os.path.join(d, 'session*.avi')}", f"--out_dir={os.path.join(d, 'beam')}",
            f"--seats_dir={os.path.join(d, 'seats')}", "--cpu_devices=1", *common, "--",
            "--direct_running_mode=multi_processing", f"--direct_num_workers={FLAGS.workers}"])
        print(f"beam ({FLAGS.workers} workers): {times['beam']:.1f} s", flush=True)
        same = all(open(os.path.join(d, "beam", f"session{v}{ext}"), "rb").read()
                   == open(os.path.join(d, "cli_1", f"session{v}{ext}"), "rb").read()
                   for v in range(FLAGS.videos) for ext in (".csv", ".meta.json"))
    frames = FLAGS.videos * FLAGS.frames
    results.update({"seconds": times, "frames_per_s": {k: frames / t for k, t in times.items()},
                    "speedup_beam_vs_cli": times["cli"] / times["beam"],
                    "speedup_beam_vs_cli_1": times["cli_1"] / times["beam"],
                    "beam_tables_equal_cli_1": same, "load_average_end": os.getloadavg()})
    print(f"{frames} frames: frames/s cli {results['frames_per_s']['cli']:.2f}, cli_1 "
          f"{results['frames_per_s']['cli_1']:.2f}, beam {results['frames_per_s']['beam']:.2f}; "
          f"beam tables == cli_1 tables: {same}")
    atomic_json(FLAGS.out, results)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
