"""The live facilitator over a stream of JSON lines (the schema of docs/live.md;
`experiments.gaze.live` is its command line): `stream_commands` answers each observation line
with one command line, holding the last safe command on a bad line, and `replay_observations`
gives what a facilitator observes on a replay, to compare a stream with a whole-session scan.
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ibc_jax.tasks.gaze.facilitator_export import FacilitatorError

EXIT_BAD_LINES, EXIT_GAVE_UP = 1, 3


def stream_commands(facilitator, lines, out, err=None, max_bad_lines: int = 300) -> int:
    """Runs `facilitator` over the JSON `lines` (an iterable of str: a `reset`, observations),
    writing one command per observation to `out`, one line per bad input line to `err`
    (default stderr; the last safe command is written with `"held": true`); returns the exit
    code: 0, `EXIT_BAD_LINES` when some lines were bad, `EXIT_GAVE_UP` after `max_bad_lines`
    bad lines in a row."""
    err = sys.stderr if err is None else err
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
    msgs = [json.loads(x) for x in lines if x.strip()]
    reset = msgs[0]
    head = reset.get("head", {"yaw": 0.0, "pitch": 0.0})
    facilitator.reset(reset.get("seats", {}), reset.get("robot"))
    obs = [facilitator.observe(m) for m in msgs[1:]]
    return (np.array([head["yaw"], head["pitch"]], np.float32),
            jax.tree_util.tree_map(lambda *x: jnp.stack(x), *obs))
