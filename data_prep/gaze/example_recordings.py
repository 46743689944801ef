"""The worked example of docs/own_recordings.md: a lab's files as they come off its tools.

Writes, for three short 4-person sessions at 25 fps (30 s each), what a lab would hand to
`data_prep.gaze.import_cli`:

    <out>/recordings.json            the spec (sessions, seats, files, speaker → seat maps)
    <out>/<session>/person<i>.csv    OpenFace-2-style head pose per person (frame 1-based,
                                     face_id, timestamp, confidence, success, pose_Rx, pose_Ry)
    <out>/<session>.rttm             speaker diarization (NIST RTTM), the diarizer's own
                                     speaker names

Everything comes from seat geometry and a few gaze rules written here (not the simulator):
turns of talk (log-normal lengths, the facilitator holding about 40 %); per person, dwell
segments (log-normal, median 1.5 s) whose target is drawn from the state at the segment's start
— a listener looks at the speaker (0.75), at someone else (0.10) or down at the table (0.15), a
speaker at a listener (0.55) or down; the head turns to about 80 % of the target's angle
(the eyes do the rest) along a smoothstep of 0.3 s, with 0.01 rad of noise. Faces are lost
the way trackers lose them: short dropouts (rows with `success` 0 and low confidence) and,
in session `ex2`, person 2 leaving the room for 8 s (no rows at all). The diarizer's last
segment of `ex1` runs 1.5 s past the end of the video (the import warns and cuts it).

Conventions written (docs/own_recordings.md): OpenFace's head pose in radians with
`pose_Ry = -yaw`, `pose_Rx = -pitch` of the table's L2CS convention (the importer's default
`sign_yaw = sign_pitch = -1` undoes it); seats at azimuths (degrees, + = right) around the
camera, faces 15° above it (a camera on the table).

    python -m data_prep.gaze.example_recordings --out=examples/recordings

The committed copy under `examples/recordings/` is this script's output
(`tests/gaze/test_import_recordings.py` regenerates it and compares).
"""

from __future__ import annotations

import json
import os
import re

import numpy as np

from data_prep.gaze.signs import face_to_face_directions
from ibc_jax import geometry
from ibc_jax.io import atomic_write

FPS = 25
SECONDS = 30
FACE_ELEVATION_DEG = 15.0
LABEL = "moderator"  # a lab's own label: any lower-case identifier trains and reports
# (name, seat azimuths in degrees, facilitator seat, diarizer's speaker name per seat, seed)
SESSIONS = (
    ("ex1", (0.0, 95.0, 180.0, -85.0), 0, ("spk_b", "spk_a", "spk_d", "spk_c"), 1),
    ("ex2", (0.0, 90.0, 175.0, -90.0), 0, ("SPEAKER_00", "SPEAKER_02", "SPEAKER_01",
                                           "SPEAKER_03"), 2),
    ("ex3", (10.0, 100.0, -170.0, -80.0), 0, ("A", "B", "C", "D"), 3),
)
LEAVES = {"ex2": (2, 11.0, 19.0)}       # session: (person, from s, to s) out of the room
RTTM_OVERRUN_S = {"ex1": 1.5}           # the last segment ends this long after the video
HEAD_GAIN = 0.8                          # head turns to 80 % of the gaze target's angle
SHIFT_S = 0.3                            # a head shift's duration
NOISE_RAD = 0.01
DOWN = (0.0, -0.45)                      # "down at the table": (yaw, pitch) rad


def _turns(rng, speakers: int, facilitator: int, total_s: float):
    """[(onset s, end s, seat)]: alternating turns, the facilitator holding about 40 %."""
    out, t, last = [], 0.0, -1
    while t < total_s:
        if rng.random() < 0.4 and last != facilitator:
            who = facilitator
        else:
            who = int(rng.choice([s for s in range(speakers) if s not in (facilitator, last)]))
        length = float(np.clip(3.0 * np.exp(0.5 * rng.standard_normal()), 0.8, 9.0))
        out.append((t, min(t + length, total_s), who))
        t += length + float(rng.uniform(0.1, 0.4))   # short pauses between turns
        last = who
    return out


def _speaker_at(turns, num_frames: int) -> np.ndarray:
    """[T] seat talking on each frame (-1 = nobody)."""
    out = np.full(num_frames, -1)
    for onset, end, who in turns:
        out[int(np.ceil(onset * FPS)):int(np.ceil(end * FPS))] = who
    return out


def _look_at(azimuths_rad: np.ndarray, elevation_rad: float) -> np.ndarray:
    """[P, P, 2] camera-relative (yaw, pitch) of person i looking at person j's face."""
    p = len(azimuths_rad)
    el = np.full(p, elevation_rad)
    d = np.nan_to_num(face_to_face_directions(azimuths_rad, el))
    yaw, pitch = geometry.world_to_camera_gaze(d, azimuths_rad[:, None], el[:, None])
    return np.stack([yaw, pitch], -1)


def _person_track(rng, person: int, speaker: np.ndarray, look: np.ndarray) -> np.ndarray:
    """[T, 2] head (yaw, pitch) of `person`: dwell segments, a target each, smooth shifts."""
    t_len, p = len(speaker), look.shape[0]
    target = np.zeros((t_len, 2))
    t = 0
    while t < t_len:
        n = max(int(1.5 * np.exp(0.5 * rng.standard_normal()) * FPS), 8)
        k = speaker[t]
        others = [j for j in range(p) if j != person]
        u = rng.random()
        if k >= 0 and k != person:                     # listening
            if u < 0.75:
                goal = look[person, k]
            elif u < 0.85:
                goal = look[person, int(rng.choice([j for j in others if j != k]))]
            else:
                goal = np.array(DOWN) + [rng.uniform(-0.3, 0.3), 0.0]
        elif u < 0.55:                                 # speaking, or a pause
            goal = look[person, int(rng.choice(others))]
        else:
            goal = np.array(DOWN) + [rng.uniform(-0.3, 0.3), 0.0]
        target[t:t + n] = HEAD_GAIN * np.asarray(goal)
        t += n
    # Smoothstep from the previous target to the next over SHIFT_S at every change.
    head = target.copy()
    ramp = int(SHIFT_S * FPS)
    changes = np.flatnonzero(np.any(np.diff(target, axis=0) != 0, axis=1)) + 1
    for c in changes:
        tau = np.arange(1, ramp + 1) / ramp
        w = (3 * tau ** 2 - 2 * tau ** 3)[:, None]
        end = min(c + ramp, t_len)
        head[c:end] = target[c - 1] + (target[c] - target[c - 1]) * w[:end - c]
    return head + NOISE_RAD * rng.standard_normal(head.shape)


def _openface_rows(rng, head: np.ndarray, absent: np.ndarray) -> list[str]:
    """OpenFace-style lines (header first); `absent [T]`: frames without a row."""
    t_len = len(head)
    lost = np.zeros(t_len, bool)
    t = 0
    while t < t_len:                                   # dropouts: ~0.15 starts per second
        t += int(rng.exponential(FPS / 0.15))
        n = int(rng.integers(1, 4)) if rng.random() < 0.8 else int(rng.integers(10, 40))
        lost[t:t + n] = True
        t += n
    conf = np.clip(0.93 + 0.04 * rng.standard_normal(t_len), 0.6, 0.99)
    conf[lost] = rng.uniform(0.0, 0.3, lost.sum())
    lines = ["frame, face_id, timestamp, confidence, success, pose_Rx, pose_Ry"]
    for f in range(t_len):
        if absent[f]:
            continue
        ok = not lost[f]
        # OpenFace's head pose: Ry = -yaw, Rx = -pitch of the table's convention.
        rx, ry = (-head[f, 1], -head[f, 0]) if ok else (0.0, 0.0)
        lines.append(f"{f + 1}, 0, {f / FPS:.3f}, {conf[f]:.2f}, {int(ok)}, {rx:.3f}, {ry:.3f}")
    return lines


def _rttm_lines(name: str, turns, names, absent_of, overrun_s: float) -> list[str]:
    lines = [f";; diarization of {name}.wav"]
    for i, (onset, end, who) in enumerate(turns):
        if i == len(turns) - 1:
            end += overrun_s
        gone = absent_of.get(who)
        if gone and onset < gone[1] and end > gone[0]:
            continue                                   # nobody talks from outside the room
        lines.append(f"SPEAKER {name} 1 {onset:.2f} {end - onset:.2f} <NA> <NA> {names[who]} "
                     f"<NA> <NA>")
    return lines


def make_example(out: str) -> dict:
    """Writes the example under `out` (module doc); returns the spec (also in
    `<out>/recordings.json`)."""
    sessions = []
    num_frames = FPS * SECONDS
    for name, az_deg, facilitator, speaker_names, seed in SESSIONS:
        rng = np.random.default_rng(seed)
        az = np.radians(az_deg)
        p = len(az)
        turns = _turns(rng, p, facilitator, SECONDS)
        leave = LEAVES.get(name)
        absent_of = {leave[0]: leave[1:]} if leave else {}
        speaker = _speaker_at([t for t in turns if not (
            t[2] in absent_of and t[0] < absent_of[t[2]][1] and t[1] > absent_of[t[2]][0])],
            num_frames)
        look = _look_at(az, np.radians(FACE_ELEVATION_DEG))
        files = []
        for person in range(p):
            head = _person_track(rng, person, speaker, look)
            absent = np.zeros(num_frames, bool)
            if person in absent_of:
                a, b = absent_of[person]
                absent[int(a * FPS):int(b * FPS)] = True
            rel = f"{name}/person{person}.csv"
            lines = _openface_rows(rng, head, absent)
            atomic_write(os.path.join(out, rel), lambda f, lines=lines: f.write(
                "\n".join(lines) + "\n"))
            files.append(rel)
        rttm = _rttm_lines(name, turns, speaker_names, absent_of, RTTM_OVERRUN_S.get(name, 0.0))
        atomic_write(os.path.join(out, f"{name}.rttm"), lambda f, rttm=rttm: f.write(
            "\n".join(rttm) + "\n"))
        sessions.append({
            "name": name, "facilitator": facilitator, "seat_azimuths_deg": list(az_deg),
            "gaze": {"files": files},
            "rttm": {"file": f"{name}.rttm",
                     "speakers": {n: seat for seat, n in enumerate(speaker_names)}},
        })
    spec = {
        "defaults": {"fps": FPS, "label": LABEL,
                     "seat_elevations_deg": [FACE_ELEVATION_DEG] * 4,
                     "gaze": {"format": "openface", "use": "head"}},
        "sessions": sessions,
    }
    # Lists of numbers and paths on one line each: a spec a person reads and edits.
    text = re.sub(r"\[\s+([^\[\]{}]*?)\s+\]",
                  lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]",
                  json.dumps(spec, indent=2))
    atomic_write(os.path.join(out, "recordings.json"), lambda f: f.write(text + "\n"))
    return spec


def main(argv):
    from absl import app, flags

    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    out = flags.FLAGS.out
    make_example(out)
    print(f"wrote the example recordings to {out}/ (spec: {out}/recordings.json)")


if __name__ == "__main__":
    from absl import flags

    from ibc_jax import cli

    flags.DEFINE_string("out", "examples/recordings", "Directory to write the example into.")
    cli.run(main)
