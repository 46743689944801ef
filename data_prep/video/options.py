"""The flags of how a video is processed, shared by the video scripts (`data_prep.video.cli`,
one video; `data_prep.video.beam_cli`, many on Apache Beam): every `PipelineConfig` field but
which video, output, weights and seats file, which each script names its own way."""
from __future__ import annotations

from absl import flags

from data_prep.video import pipeline

FLAGS = flags.FLAGS


def define_flags() -> None:
    """Called by the scripts' own `define_flags` (only when run)."""
    flags.DEFINE_integer("chunk_frames", 300, "Frames per resumable part file.")
    flags.DEFINE_integer("max_frames", None, "Only frames with index < max_frames.")
    flags.DEFINE_integer("stride", 1, "Process every stride-th frame.")
    flags.DEFINE_enum("detector", "haar", ["haar", "yunet"], "Face detector.")
    flags.DEFINE_string("yunet_model", None, "ONNX model for --detector=yunet (user-supplied).")
    flags.DEFINE_enum("l2cs_arch", "full", ["full", "tiny"], "L2CS trunk (tiny: tests only).")
    flags.DEFINE_enum("bins", "gaze360", ["gaze360", "mpiigaze"], "Weights' bin layout.")
    flags.DEFINE_integer("batch_size", 8, "L2CS batch size (rounded up to a multiple of the "
                         "devices).")
    flags.DEFINE_integer("cpu_devices", 0, "On a CPU: devices the L2CS faces are split over, "
                         "each running its own faces (0: one per usable core, the fastest; 1: "
                         "one device whose operations use all cores). Ignored on a GPU.")
    flags.DEFINE_float("seat_fov_deg", 75.0, "Horizontal FOV of the per-seat crop (degrees).")
    flags.DEFINE_integer("discover_frames", 8, "Frames sampled for seat discovery (no --seats).")
    flags.DEFINE_integer("facilitator_seat", 0, "Facilitator seat index for discovered seats "
                         "(seats are numbered by azimuth from -180°; printed when discovered).")
    flags.DEFINE_string("facilitator_type", "unknown", "Facilitator label of the gaze table: "
                        "lower-case letters, digits, underscores (the simulator's teacher, "
                        "music_teacher, musician, or your own, e.g. robot); needed unless the "
                        "seats file gives one.")
    flags.DEFINE_bool("contact_sheets", False, "Also write <out>.contact/seat-N.png: per seat a "
                      "strip of sampled crops with the picked face box.")
    flags.DEFINE_bool("progress", True, "Show a tqdm progress bar.")


def config_from_flags(video: str | None, out: str | None, weights: str | None,
                      seats: str | None) -> pipeline.PipelineConfig:
    """The `PipelineConfig` of these flags for one video, output, weights and seats file."""
    return pipeline.PipelineConfig(
        video=video, out=out, weights=weights or None, seats=seats or None,
        chunk_frames=FLAGS.chunk_frames, max_frames=FLAGS.max_frames,
        stride=FLAGS.stride, detector=FLAGS.detector, yunet_model=FLAGS.yunet_model,
        l2cs_arch=FLAGS.l2cs_arch, bins=FLAGS.bins, batch_size=FLAGS.batch_size,
        seat_fov_deg=FLAGS.seat_fov_deg, discover_frames=FLAGS.discover_frames,
        facilitator_seat=FLAGS.facilitator_seat,
        facilitator_type=FLAGS.facilitator_type, contact_sheets=FLAGS.contact_sheets,
        progress=FLAGS.progress)
