"""Gaze statistics measured from a gaze table (and a speaker track), to compare with the
literature: who looks at whom, dwell times, head-shift durations and peak speeds.

Everything is measured from the trajectories themselves (not from the simulator's events),
with the project's one looked-at rule and one shift segmentation (`ibc_jax.tasks.gaze.metrics`:
`looked_at` within `LOOK_TOLERANCE` of a face's direction, from the table's face directions or
seats; `shift_runs` above `SHIFT_SPEED`), so the simulator is validated with the definitions
the policies are scored with.
"""

from __future__ import annotations

import numpy as np

from data_prep.gaze.table import GazeTable, face_directions
from ibc_jax.geometry import look_at_angles
from ibc_jax.tasks.gaze import metrics

# The constants the statistics are measured with: the policies' (for the report's header).
LOOK_TOLERANCE, SHIFT_SPEED = metrics.LOOK_TOLERANCE, metrics.SHIFT_SPEED

LITERATURE = {
    # statistic: (low, high, source)
    "listener_looks_at_speaker": (0.60, 0.90, "~75% (Argyle & Cook 1976)"),
    "speaker_looks_at_listeners": (0.25, 0.55, "~40% (Argyle & Cook 1976)"),
    "listen_speak_ratio": (1.4, 3.0, "~2x (Kendon 1967)"),
    "dwell_median_s": (1.0, 3.0, "log-normal, medians 1-3 s"),
    "shift_duration_s_20_90deg": (0.3, 0.65, "0.3-0.6 s for 20-90 deg"),
    "shift_peak_speed_deg_s": (50.0, 400.0, "1.875 A / T"),
}


def who_looks_at_whom(table: GazeTable, tolerance: float = metrics.LOOK_TOLERANCE) -> np.ndarray:
    """`[T, P]` index of the person each person looks at, −1 = nobody (or an invalid frame)."""
    az, el = face_directions(table)
    targets = look_at_angles(az, el)                                   # [T, P, P, 2]
    gaze = np.stack([table.yaw, table.pitch], -1)                      # [T, P, 2]
    p = table.num_people
    others = np.broadcast_to(~np.eye(p, dtype=bool), targets.shape[:-1])
    who = metrics.looked_at(gaze, targets, others, tolerance)
    return np.where(table.valid, who, -1)


def shifts_and_dwells(yaw, pitch, valid, fps, threshold: float = metrics.SHIFT_SPEED):
    """Per person: shift amplitudes (rad), durations (s), peak speeds (rad/s), and dwell
    durations (s, between consecutive shift onsets), from `metrics.shift_runs`. A shift counts
    when it lasts at least 2 steps, away from the table's ends, on valid frames around it; its
    duration and amplitude run from onset to offset, where the speed falls below a quarter of
    the threshold (the shift's ramps below the I-VT threshold are part of the movement)."""
    g = np.stack([yaw, pitch], -1)
    speed = np.linalg.norm(np.diff(g, axis=0), axis=-1) * fps
    starts, ends, moving, ok = metrics.shift_runs(g, fps, valid, threshold)
    s, e = starts[moving], ends[moving]
    good = (e - s >= 2) & (s > 0) & (e < len(speed))
    if len(s):
        good &= np.array([ok[max(a - 1, 0):b + 1].all() for a, b in zip(s, e, strict=True)])
    s, e = s[good], e[good]
    amp, dur, peak = [], [], []
    for a, b in zip(s, e, strict=True):
        a0, b0 = a, b
        while a0 > 0 and ok[a0 - 1] and speed[a0 - 1] > threshold / 4:
            a0 -= 1
        while b0 < len(speed) and ok[b0] and speed[b0] > threshold / 4:
            b0 += 1
        amp.append(np.linalg.norm(g[b0] - g[a0]))
        dur.append((b0 - a0) / fps)
        peak.append(speed[a:b].max())
    dwell = np.diff(s) / fps if len(s) > 1 else np.zeros(0)
    return np.array(amp), np.array(dur), np.array(peak), dwell


def session_statistics(table: GazeTable, speaker: np.ndarray) -> dict:
    """Literature-comparable statistics of one session, for participants and the facilitator.

    `speaker [T]`: the person speaking on each frame.
    """
    look = who_looks_at_whom(table)
    p, fac = table.num_people, table.facilitator_person
    parts = table.participants
    listen, speak = [], []
    for i in parts:
        v = table.valid[:, i]
        lis = v & (speaker != i)
        listen.append(((look[:, i] == speaker) & lis).sum() / max(lis.sum(), 1))
        spk = v & (speaker == i)
        speak.append(((look[:, i] >= 0) & spk).sum() / max(spk.sum(), 1))
    amps, durs, peaks, dwells = [], [], [], []
    for i in range(p):
        a, d, pk, dw = shifts_and_dwells(table.yaw[:, i], table.pitch[:, i],
                                         table.valid[:, i], table.fps)
        amps.append(a), durs.append(d), peaks.append(pk), dwells.append(dw)
    amps, durs, peaks = np.concatenate(amps), np.concatenate(durs), np.concatenate(peaks)
    big = (amps > np.deg2rad(20)) & (amps < np.deg2rad(90))
    v = table.valid[:, fac]
    f_spk = v & (speaker == fac)
    f_lis = v & (speaker != fac)
    _, _, _, f_dw = shifts_and_dwells(table.yaw[:, fac], table.pitch[:, fac], v, table.fps)
    listen_m, speak_m = float(np.mean(listen)), float(np.mean(speak))
    return {
        "listener_looks_at_speaker": listen_m,
        "speaker_looks_at_listeners": speak_m,
        "listen_speak_ratio": listen_m / max(speak_m, 1e-9),
        "dwell_median_s": float(np.median(np.concatenate(dwells[1:] if fac == 0 else dwells))),
        "shift_duration_s_20_90deg": float(np.median(durs[big])) if big.any() else float("nan"),
        "shift_peak_speed_deg_s": float(np.rad2deg(np.median(peaks[big]))) if big.any()
        else float("nan"),
        "facilitator_speaking_share": float(np.mean(speaker == fac)),
        "facilitator_looks_at_participants_speaking":
            float(((look[:, fac] >= 0) & f_spk).sum() / max(f_spk.sum(), 1)),
        "facilitator_looks_at_speaker_listening":
            float(((look[:, fac] == speaker) & f_lis).sum() / max(f_lis.sum(), 1)),
        "facilitator_dwell_median_s": float(np.median(f_dw)) if len(f_dw) else float("nan"),
        "facilitator_mean_pitch": float(np.nanmean(table.pitch[:, fac])),
        "valid_fraction": float(table.valid.mean()),
    }
