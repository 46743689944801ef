"""CLI: 360° videos -> gaze tables on Apache Beam (`data_prep.video.beam`; docs/scale.md).

  python -m data_prep.video.beam_cli --videos='recordings/*.mp4' --out_dir=data/gaze/corpus \
      --weights=L2CSNet_gaze360.pkl [--seats_dir=seats/] [--chunk_frames=300 ...] \
      -- --direct_running_mode=multi_processing --direct_num_workers=2

The flags before `--` are those of `data_prep.video.cli` (but `--videos`, `--out_dir`,
`--seats_dir` in place of `--video`, `--out`, `--seats`; `--cpu_devices` per worker, default 1);
those after it are Beam's pipeline options (runner, workers). Exit code 2 when a video failed
(each one named; the others' tables are written).
"""
from __future__ import annotations

import logging as py_logging
import os
import time

from absl import flags, logging

from data_prep.video import options, pipeline
from ibc_jax import cli
from ibc_jax.errors import UserError

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_list("videos", None, "Equirectangular 360° videos: globs or paths, "
                      "comma-separated (quote the globs).")
    flags.DEFINE_string("out_dir", None, "Folder of the gaze tables (<stem>.csv, .meta.json, "
                        ".csv.parts/); may be the gaze corpus folder.")
    flags.DEFINE_string("seats_dir", None, "Folder of seats files <stem>.seats.json (a video "
                        "without one gets its seats discovered, written to <out_dir>).")
    flags.DEFINE_bool("seek", True, "Reach each chunk by seeking (frame-exact for "
                      "constant-frame-rate streams); --noseek decodes the frames before it.")
    flags.DEFINE_string("weights", None, "L2CS-Net weights (L2CSNet_gaze360.pkl), user-supplied; "
                        "read once by each worker. Without it: detection only, NaN gaze.")
    options.define_flags()
    FLAGS.set_default("cpu_devices", 1)
    FLAGS.set_default("progress", False)


def main(argv):
    beam_args = argv[1:]
    try:
        from data_prep.video import beam
    except ImportError as e:
        raise UserError(f"Apache Beam is not installed ({e}): pip install -e '.[beam]'") from None
    py_logging.getLogger("apache_beam").setLevel(py_logging.WARNING)
    if not FLAGS.videos:
        raise UserError("--videos (globs or paths of 360° videos) is required")
    if not FLAGS.out_dir:
        raise UserError("--out_dir (folder of the gaze tables) is required")
    if FLAGS.seats_dir and not os.path.isdir(FLAGS.seats_dir):
        raise UserError(f"--seats_dir '{FLAGS.seats_dir}' is not a folder")
    if FLAGS.cpu_devices < 0:
        raise UserError(f"--cpu_devices must be >= 0 (0: one per usable core), got "
                        f"{FLAGS.cpu_devices}")
    base = options.config_from_flags("-", "-", FLAGS.weights, None)
    configs = beam.video_configs(FLAGS.videos, FLAGS.out_dir, base, FLAGS.seats_dir)
    for cfg in configs.values():
        cfg.validate()  # flags and files, before any worker starts
    if base.weights:  # a bad weights file: one line now, not a failure in every worker
        from data_prep.video import convert

        convert.load_l2cs_weights(base.weights, pipeline.make_arch(base))
    settings = beam.WorkerSettings(cpu_devices=FLAGS.cpu_devices, seek=FLAGS.seek)
    t0 = time.time()
    rows = beam.run(configs, base, settings, beam_args, FLAGS.out_dir)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("written", "done", "failed")}
    print(f"{len(rows)} video(s) in {time.time() - t0:.1f} s: {counts['written']} table(s) "
          f"written, {counts['done']} already done, {counts['failed']} failed; "
          f"{os.path.join(FLAGS.out_dir, beam.SUMMARY)}", flush=True)
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        logging.error("%s: %s", r["video"], r["error"])
    if failed:
        raise UserError(f"{len(failed)} of {len(rows)} video(s) failed; first: "
                        f"{failed[0]['error']}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
