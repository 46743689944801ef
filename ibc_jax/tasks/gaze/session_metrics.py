"""Whole-session measures of a facilitator's gaze against the human's (NumPy): how a robot is
judged over a conversation, not over 50-frame windows whose end the human chose.

With the project's one looked-at rule and shift segmentation (`metrics.looked_at`,
`metrics.shift_runs`, `primitives.shift_extents`):

* `speaker_gaze`: of the frames on which a participant speaks, the fraction spent looking at a
  speaking participant (listeners look at the speaker ~70–88 % of the time in 4-person talk:
  Vertegaal et al. 2000, Argyle & Cook 1976);
* `turn_latency_s`: after each change of speaker to a participant who did not speak before,
  the time until the gaze reaches that participant's face (within `max_latency_s`; the
  fraction that never does is `turns_missed`);
* `dwell_s`: fixation durations (runs of slow steps on usable frames that do not touch the
  session's ends); `shifts_per_min`; `shift_amplitude_rad`; `shift_sparc`: SPARC of each
  shift's speed profile;
* `turn_onsets`: when shifts begin after a turn starts — the rate of shift onsets per second of
  the frames that lie a given time after the latest turn start, against the rate over every
  frame (lift 1: the turns say nothing about when the head moves).

`session_figures(traj, stream)` gives them for one trajectory; `compare` the robot's against
the human's (Wasserstein-1 of the distributions, medians, differences).
"""

from __future__ import annotations

import numpy as np

from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.primitives import shift_extents
from ibc_jax.tasks.gaze.session import SessionStream
from ibc_jax.tasks.gaze.turn_timing import turn_onsets

MAX_LATENCY_S = 3.0
TURN_ONSET_WINDOW_S = 1.0   # `turn_onset_lift`: the onset rate in the first second after a turn


def looked_at_slots(traj: np.ndarray, stream: SessionStream) -> np.ndarray:
    """`[T]` the participant slot `traj [T, 2]` looks at on each frame (−1: nobody)."""
    return metrics.looked_at(traj, stream.faces, stream.present > 0)


def speaker_gaze(traj: np.ndarray, stream: SessionStream, valid=None) -> float:
    """Fraction of participant-speech frames (usable under `valid [T]`) on which `traj [T, 2]`
    looks at a speaking participant; NaN without such frames."""
    who = looked_at_slots(traj, stream)
    spk = stream.speaking[:, 1:] > 0
    frames = spk.any(-1) & (np.ones(len(traj), bool) if valid is None else valid)
    if not frames.any():
        return float("nan")
    hit = np.take_along_axis(spk, np.clip(who, 0, None)[:, None], 1)[:, 0] & (who >= 0)
    return float(hit[frames].mean())


def turn_latencies(traj: np.ndarray, stream: SessionStream, valid=None,
                   max_latency_s: float = MAX_LATENCY_S) -> tuple[np.ndarray, int]:
    """`(latencies [N] s, missed)`: for every frame on which a participant starts speaking
    while not speaking before (a new speaker), the time until `traj` looks at that
    participant, if within `max_latency_s`, else a miss. Turns whose window has unusable
    frames (`valid [T]`) are skipped."""
    who = looked_at_slots(traj, stream)
    spk = stream.speaking[:, 1:] > 0
    starts = np.argwhere(spk[1:] & ~spk[:-1]) + [1, 0]              # [(frame, slot)]
    horizon = int(round(max_latency_s * stream.fps))
    out, missed = [], 0
    ok = np.ones(len(traj), bool) if valid is None else np.asarray(valid, bool)
    for frame, slot in starts:
        end = min(frame + horizon, len(traj))
        if end - frame < horizon or not ok[frame:end].all():
            continue
        if who[frame - 1] == slot:      # already looking at them: no turn to make
            continue
        hits = np.flatnonzero(who[frame:end] == slot)
        if len(hits):
            out.append(hits[0] / stream.fps)
        else:
            missed += 1
    return np.asarray(out, float), missed


def shift_figures(traj: np.ndarray, fps: float, valid=None):
    """`(dwell [F] s, amplitudes [S] rad, sparc [S], shifts)`: fixations of usable frames not
    touching the ends, shift amplitudes and per-shift SPARC (speed profile over the shift's
    extent), and the number of shifts."""
    x = np.asarray(traj, float)
    ok = np.ones(len(x), bool) if valid is None else np.asarray(valid, bool)
    starts, ends, moving, usable = metrics.shift_runs(x, fps, ok)
    dwell = [(b - a) / fps for a, b, m in zip(starts, ends, moving, strict=True)
             if not m and a > 0 and b < len(usable) and usable[a:b].all()]
    on, off = shift_extents(x, fps, ok)
    speed = np.linalg.norm(np.diff(x, axis=0), axis=-1) * fps
    amps, sparcs = [], []
    for a, b in zip(on, off, strict=True):
        amps.append(float(np.linalg.norm(x[b] - x[a])))
        sparcs.append(metrics.sparc(speed[max(a - 2, 0):b + 2], fps))
    return np.asarray(dwell), np.asarray(amps), np.asarray(sparcs), len(on)


def session_figures(traj: np.ndarray, stream: SessionStream, valid=None) -> dict:
    """Every whole-session figure of one trajectory `[T, 2]` on `stream` (`valid [T]`: the
    frames that count, e.g. the human's usable ones)."""
    ok = np.ones(len(traj), bool) if valid is None else np.asarray(valid, bool)
    dwell, amps, sparcs, shifts = shift_figures(traj, stream.fps, ok)
    lat, missed = turn_latencies(traj, stream, ok)
    minutes = ok.sum() / stream.fps / 60.0
    med = lambda x: float(np.median(x)) if len(x) else float("nan")
    after = turn_onsets(traj, stream, ok, max_lag_s=TURN_ONSET_WINDOW_S,
                        bin_s=TURN_ONSET_WINDOW_S)
    return {"speaker_gaze": speaker_gaze(traj, stream, ok),
            "turn_onset_lift": float(after["lift"][0]),
            "turn_latency_median_s": med(lat), "turns": int(len(lat) + missed),
            "turns_missed": missed / max(len(lat) + missed, 1),
            "dwell_median_s": med(dwell), "shifts_per_min": shifts / max(minutes, 1e-9),
            "shift_amplitude_median_rad": med(amps),
            "shift_sparc_mean": float(np.nanmean(sparcs)) if len(sparcs) else float("nan"),
            "minutes": float(minutes),
            "_dwell": dwell, "_amplitudes": amps, "_latencies": lat}


def compare(robot: dict, human: dict) -> dict:
    """The robot's figures beside the human's: `<name>` and `<name>_human` for each figure,
    `dwell_w1_s`, `amplitude_w1_rad`, `latency_w1_s` (Wasserstein-1 of the distributions)."""
    out = {k: v for k, v in robot.items() if not k.startswith("_")}
    out.update({f"{k}_human": v for k, v in human.items() if not k.startswith("_")})
    out["dwell_w1_s"] = metrics.wasserstein1(robot["_dwell"], human["_dwell"])
    out["amplitude_w1_rad"] = metrics.wasserstein1(robot["_amplitudes"], human["_amplitudes"])
    out["latency_w1_s"] = metrics.wasserstein1(robot["_latencies"], human["_latencies"])
    return out
