"""CLI: 360° video -> gaze table CSV.

  python -m data_prep.video.cli --video=session.mp4 --out=gaze.csv \
      [--weights=L2CSNet_gaze360.pkl] [--seats=seats.json] [--chunk_frames=300]
"""
from __future__ import annotations

from absl import app, flags, logging

from data_prep.video import options, pipeline
from ibc_jax import cli, devices

FLAGS = flags.FLAGS


def define_flags() -> None:
    """Defined only when run as a script, so importing this module never clashes."""
    flags.DEFINE_string("video", None, "Equirectangular 360° video (W = 2H).")
    flags.DEFINE_string("weights", None, "L2CS-Net weights (L2CSNet_gaze360.pkl), user-supplied. "
                        "Without it: detection only, NaN gaze.")
    flags.DEFINE_string("seats", None, "Seats JSON (see docs/video.md); default: discover seats "
                        "and write them to <out>.seats.json (edit it and pass it here).")
    flags.DEFINE_string("out", None, "Output gaze table CSV; parts go to <out>.parts/.")
    options.define_flags()


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    devices.use_cpu_cores_as_devices(FLAGS.cpu_devices, "--cpu_devices")  # before JAX
    summary = pipeline.run(options.config_from_flags(FLAGS.video, FLAGS.out, FLAGS.weights,
                                                   FLAGS.seats))
    logging.info("done: %d rows, %d frames", summary["rows"], summary["frames_in_table"])


if __name__ == "__main__":
    define_flags()
    cli.run(main)
