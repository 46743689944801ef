"""A recorded session replayed as the live facilitator's input stream, JSON lines on stdout or
in a file (`data_prep.gaze.replay.observation_lines`; docs/live.md).

    python -m data_prep.gaze.stream_replay --table=data/gaze/corpus/s01_teacher_6p.csv \
        --out=s01.jsonl [--start_s=60 --seconds=60]
"""

from __future__ import annotations

import sys

from absl import flags

from data_prep.gaze.replay import observation_lines
from data_prep.gaze.table import read_table
from ibc_jax import cli


def define_flags() -> None:
    flags.DEFINE_string("table", None, "Gaze table (.csv with its .meta.json sidecar).")
    flags.DEFINE_string("out", "-", "Where to write the JSON lines ('-': stdout).")
    flags.DEFINE_float("start_s", 0.0, "Start of the replay in the session (s).")
    flags.DEFINE_float("seconds", None, "Length of the replay (s); default: to the end.")
    flags.mark_flag_as_required("table")


def main(_):
    f = flags.FLAGS
    table = read_table(f.table)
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

