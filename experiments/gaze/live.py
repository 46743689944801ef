"""The live facilitator on a stream: observations in as JSON lines, one head command out per
line (docs/live.md has the schema and a ROS 2 wrapper).

    python -m data_prep.gaze.stream_replay --table=data/gaze/corpus/s01_teacher_6p.csv \
        | python -m experiments.gaze.live --facilitator=runs/live/export/teacher_fold0 > cmd.jsonl

Input lines: an optional `{"type": "reset", "seats": {id: {"azimuth", "elevation"}}, "robot":
{...}, "head": {"yaw", "pitch"}}` (a new session; also sent first by `stream_replay`), then
observations `{"stamp": s, "persons": [{"id", "is_speaking", "face": {...}?, "gaze": {"yaw",
"pitch"}?}],
"robot_is_speaking": bool?}`. Output lines: `{"stamp", "yaw", "pitch", "target_id", "state"}`
(`ibc_jax.tasks.gaze.facilitator.Facilitator.step`), plus `"held": true` on a line whose
input was bad.

Bad input (a line that is not JSON, a missing field, a NaN, a stamp going back, an unknown
person beyond the five slots) is one line on stderr naming the input line and the field; the
stream writes the last safe command (`"held": true`) and goes on. It stops with exit code 3
after `--max_bad_lines` bad lines in a row (nothing usable is arriving); it ends with 1 when
some lines were bad, 0 when none.
"""

from __future__ import annotations

import sys

from absl import flags

from ibc_jax import cli
from ibc_jax.errors import UserError


def define_flags() -> None:
    flags.DEFINE_string("facilitator", None, "Export directory of a facilitator "
                        "(`make live-facilitator` writes runs/live/export/<label>_fold<f>).")
    flags.DEFINE_string("input", "-", "JSON lines to read ('-': stdin).")
    flags.DEFINE_string("output", "-", "Where to write the commands ('-': stdout).")
    flags.DEFINE_integer("max_bad_lines", 300, "Bad lines in a row before giving up (exit 3).")
    flags.DEFINE_integer("seed", 0, "The sampler's seed.")
    flags.mark_flag_as_required("facilitator")


def main(_):
    from ibc_jax.tasks.gaze.facilitator import Facilitator
    from ibc_jax.tasks.gaze.facilitator_stream import stream_commands

    f = flags.FLAGS
    cli.quiet_libraries()
    facilitator = Facilitator.load(f.facilitator, seed=f.seed)
    try:
        src = sys.stdin if f.input == "-" else open(f.input, encoding="utf-8")
        dst = sys.stdout if f.output == "-" else open(f.output, "w", encoding="utf-8")
    except OSError as e:
        raise UserError(f"{e.filename}: {e.strerror}") from None
    with src, dst:
        code = stream_commands(facilitator, src, dst, max_bad_lines=f.max_bad_lines)
    sys.exit(code)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
