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

import json
import sys

from absl import flags

from ibc_jax import cli
from ibc_jax.errors import UserError

EXIT_BAD_LINES, EXIT_GAVE_UP = 1, 3


def stream(facilitator, lines, out, err=sys.stderr, max_bad_lines: int = 300) -> int:
    """Runs `facilitator` over the JSON `lines` (an iterable of str), writing one command per
    observation to `out`; returns the exit code (module doc)."""
    from ibc_jax.tasks.gaze.facilitator import FacilitatorError

    bad_total, bad_run, last = 0, 0, None
    for number, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            try:
                msg = json.loads(raw)
            except json.JSONDecodeError as e:
                raise FacilitatorError(f"not JSON ({e.msg}, column {e.colno})") from None
            if isinstance(msg, dict) and msg.get("type") == "reset":
                head = msg.get("head")
                facilitator.reset(msg.get("seats", {}), msg.get("robot"),
                                  None if head is None else (head.get("yaw", 0.0),
                                                             head.get("pitch", 0.0)))
                last = None
                continue
            command = facilitator.step(msg)
            bad_run = 0
        except FacilitatorError as e:
            bad_total += 1
            bad_run += 1
            print(f"line {number}: {e}", file=err, flush=True)
            if bad_run >= max_bad_lines:
                print(f"line {number}: {bad_run} bad lines in a row: giving up", file=err,
                      flush=True)
                return EXIT_GAVE_UP
            if last is None:
                continue  # nothing safe to hold yet
            command = {**last, "held": True}
        out.write(json.dumps(command) + "\n")
        last = {k: v for k, v in command.items() if k != "held"}
    out.flush()
    return EXIT_BAD_LINES if bad_total else 0


def replay_observations(facilitator, lines):
    """`(head [2], LiveObs [T])`: what `facilitator` observes on each observation line of a
    replay that starts with a `reset` (for comparing a stream with a whole-session scan)."""
    import jax
    import numpy as np

    msgs = [json.loads(x) for x in lines if x.strip()]
    reset = msgs[0]
    head = reset.get("head", {"yaw": 0.0, "pitch": 0.0})
    facilitator.reset(reset.get("seats", {}), reset.get("robot"))
    obs = [facilitator.observe(m) for m in msgs[1:]]
    return (np.array([head["yaw"], head["pitch"]], np.float32),
            jax.tree_util.tree_map(lambda *x: jax.numpy.stack(x), *obs))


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

    f = flags.FLAGS
    cli.quiet_libraries()
    facilitator = Facilitator.load(f.facilitator, seed=f.seed)
    try:
        src = sys.stdin if f.input == "-" else open(f.input, encoding="utf-8")
        dst = sys.stdout if f.output == "-" else open(f.output, "w", encoding="utf-8")
    except OSError as e:
        raise UserError(f"{e.filename}: {e.strerror}") from None
    with src, dst:
        code = stream(facilitator, src, dst, max_bad_lines=f.max_bad_lines)
    sys.exit(code)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
