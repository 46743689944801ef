"""A recorded session replayed as the live facilitator's input stream: JSON lines, one
observation per frame, in the schema of docs/live.md (`python -m data_prep.gaze.stream_replay`
writes them).

The first line is a `reset` (the seats of the participants and of the facilitator, whose place
the robot takes, seen from the 360° camera, and the head's start: where the facilitator
looked), then one line per frame: `stamp` (s), and per
participant its `id`, `face` direction (the table's face columns, else its seat), `gaze`
(face-relative yaw / pitch, when valid) and `is_speaking`; `robot_is_speaking` is the human
facilitator's speech (the robot speaks when the facilitator it replaces did). Add speech from
an RTTM first with `data_prep.gaze.rttm.add_rttm` (or `make import-recordings`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import numpy as np

from data_prep.gaze.table import GazeTable, face_directions
from ibc_jax.errors import UserError


def _r(x: float) -> float:
    return float(x)  # JSON keeps a float's shortest repr: the replay is exact


def observation_lines(table: GazeTable, start_s: float = 0.0,
                      seconds: float | None = None) -> Iterator[str]:
    """The `reset` line, then one observation line per frame of `table` from `start_s` for
    `seconds` (None: to the end)."""
    f = table.facilitator_person
    az, el = face_directions(table)
    first = max(int(math.floor(start_s * table.fps)), 0)
    last = table.num_frames if seconds is None else min(
        table.num_frames, first + int(round(seconds * table.fps)))
    if first >= last:
        raise UserError(f"{table.name}: nothing to replay from {start_s} s (the table has "
                        f"{table.num_frames / table.fps:.1f} s)")
    parts = table.participants
    seat = lambda p: {"azimuth": _r(az[first, p]), "elevation": _r(el[first, p])}
    reset = {"type": "reset", "session": table.name, "fps": table.fps, "robot": seat(f),
             "seats": {f"p{p}": seat(p) for p in parts}}
    valid = np.flatnonzero(table.valid[first:, f])
    if len(valid):  # the robot's head starts where the facilitator looked
        k = first + int(valid[0])
        reset["head"] = {"yaw": _r(table.yaw[k, f]), "pitch": _r(table.pitch[k, f])}
    yield json.dumps(reset)
    for t in range(first, last):
        persons = []
        for p in parts:
            person = {"id": f"p{p}", "face": {"azimuth": _r(az[t, p]),
                                              "elevation": _r(el[t, p])},
                      "is_speaking": bool(table.speaking[t, p]) if table.speaking is not None
                      else False}
            if table.valid[t, p]:
                person["gaze"] = {"yaw": _r(table.yaw[t, p]), "pitch": _r(table.pitch[t, p])}
            persons.append(person)
        line = {"stamp": _r((t - first) / table.fps), "persons": persons,
                "robot_is_speaking": bool(table.speaking[t, f]) if table.speaking is not None
                else False}
        yield json.dumps(line)
