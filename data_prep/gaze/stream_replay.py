"""A recorded session replayed as the live facilitator's input stream, JSON lines on stdout or
in a file (`data_prep.gaze.replay.observation_lines`; docs/live.md).

    python -m data_prep.gaze.stream_replay --table=data/gaze/corpus/s01_teacher_6p.csv \
        --out=s01.jsonl [--start_s=60 --seconds=60]
    python -m data_prep.gaze.stream_replay --table=lab/g1.csv --rttm=lab/g1.rttm \
        --speakers='{"spk_a": 1, "spk_b": 0}'
    python -m data_prep.gaze.stream_replay --video=session.mp4 --weights=L2CSNet_gaze360.pkl \
        --facilitator_type=robot [--rttm=... --speakers=...]

`--rttm` adds speech from a diarization (`rttm.add_rttm`, speaker → seat map `--speakers`,
JSON). `--video` first runs the 360° video pipeline (`data_prep.video.pipeline`, resumable;
its table is written next to the video as `<video>.gaze.csv`, reused when present), then
replays that table: the L2CS forward costs ~0.14 s per face on a 2-core CPU, so a video is
replayed offline, not at its own pace.
"""

from __future__ import annotations

import sys

from absl import flags

from data_prep.gaze.replay import observation_lines
from data_prep.gaze.table import read_table
from ibc_jax import cli


def define_flags() -> None:
    flags.DEFINE_string("table", None, "Gaze table (.csv with its .meta.json sidecar).")
    flags.DEFINE_string("video", None, "A 360° video instead of a table (run through the video "
                        "pipeline first).")
    flags.DEFINE_string("weights", None, "L2CS-Net weights for --video (user-supplied).")
    flags.DEFINE_string("seats", None, "Seats file for --video (default: discovered).")
    flags.DEFINE_string("facilitator_type", "unknown", "Facilitator label for --video.")
    flags.DEFINE_string("rttm", None, "RTTM diarization to add speech from.")
    flags.DEFINE_string("speakers", None, "JSON map of the RTTM's speakers to seats.")
    flags.DEFINE_string("out", "-", "Where to write the JSON lines ('-': stdout).")
    flags.DEFINE_float("start_s", 0.0, "Start of the replay in the session (s).")
    flags.DEFINE_float("seconds", None, "Length of the replay (s); default: to the end.")


def replay_table(table=None, video=None, weights=None, seats=None, facilitator_type="unknown",
                 rttm=None, speakers=None):
    """The gaze table to replay: `table`, or the one the video pipeline makes of `video`; with
    speech from `rttm` (speakers: a JSON map of its speaker names to seats) if given."""
    import json as json_

    from ibc_jax.errors import UserError

    if (table is None) == (video is None):
        raise UserError("give one of --table or --video")
    if video is not None:
        from data_prep.video import pipeline

        table = f"{video}.gaze.csv"
        pipeline.run(pipeline.PipelineConfig(video=video, out=table, weights=weights,
                                             seats=seats, facilitator_type=facilitator_type,
                                             progress=False))
    t = read_table(table)
    if rttm is not None:
        from data_prep.gaze.rttm import add_rttm

        if not speakers:
            raise UserError("--rttm needs --speakers (a JSON map of speakers to seats)")
        try:
            mapping = json_.loads(speakers)
        except json_.JSONDecodeError as e:
            raise UserError(f"--speakers: not JSON ({e.msg})") from None
        t = add_rttm(t, rttm, mapping)
    return t


def main(_):
    f = flags.FLAGS
    table = replay_table(f.table, f.video, f.weights, f.seats, f.facilitator_type, f.rttm,
                         f.speakers)
    lines = observation_lines(table, f.start_s, f.seconds)
    if f.out == "-":
        for line in lines:
            sys.stdout.write(line + "\n")
        return
    from ibc_jax.io import atomic_write

    atomic_write(f.out, lambda fh: fh.writelines(line + "\n" for line in lines))
    print(f"wrote {f.out}", file=sys.stderr)


if __name__ == "__main__":
    define_flags()
    cli.run(main)

