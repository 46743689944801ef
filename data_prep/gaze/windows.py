"""A gaze table cut into the gaze task's episodes (`ibc_jax.tasks.gaze.episodes.Episodes`),
exactly as the paper: 50 frames from t, goal = facilitator gaze at t + 49.

Per frame the episodes hold the facilitator's gaze (yaw, pitch, rad), its velocity
(G_f[t] - G_f[t-1]) * fps (rad/s, 0 on a session's first frame, `fps` the table's), every
participant's gaze in seat order, zero-padded to 5 with a mask, the table's frame rate, and,
when the table has a `speaking` column, every seat's speech activity (the facilitator first),
and on every frame the direction in which the facilitator would look at each participant's
face (`Episodes.faces`, from the table's face columns or its seats: `participant_faces`).
What a policy sees of them is `ibc_jax.tasks.gaze.observation`'s layout.

Missing data: gaps of at most `max_gap` invalid frames between valid ones are linearly
interpolated. What else happens is the `require_participants` rule of `make_episodes`:
  * True (default; the paper protocol, what `make run` uses): episodes touching a longer gap
    (or a gap at the session's edge) of anyone are dropped, so m1..m5 are constant in an episode;
  * False (for real recordings, where faces drop out): only a long gap in the facilitator's gaze
    drops an episode; a participant missing beyond `max_gap` is zeroed on those frames and
    flagged 0 in that frame's mask (`Episodes.valid`, the per-frame mask).
"""

from __future__ import annotations

import numpy as np

from data_prep.gaze.table import GazeTable, face_directions
from ibc_jax.errors import UserError
from ibc_jax.geometry import look_from
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH, MAX_PARTICIPANTS, SPEAKING_DIM, Episodes
from ibc_jax.tasks.gaze.session import SessionStream


def check_episode_settings(stride, max_gap, length=EPISODE_LENGTH) -> None:
    """`UserError` naming the first bad setting: `stride` (frames between episode starts) an
    integer >= 1, `max_gap` (longest interpolated gap, frames) an integer >= 0, `length`
    (frames per episode) an integer >= 2."""
    for name, value, minimum, what in (
            ("stride", stride, 1, "frames between episode starts"),
            ("max_gap", max_gap, 0, "longest gap of invalid frames interpolated"),
            ("length", length, 2, "frames per episode")):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
            raise UserError(f"{name} ({what}) must be an integer >= {minimum}, got {value!r}")


def fill_gaps(values: np.ndarray, valid: np.ndarray, max_gap: int):
    """Linear interpolation over short invalid runs of a `[T]` series.

    Returns `(filled [T], usable [T] bool)`: runs of <= `max_gap` invalid frames with valid
    frames on both sides are interpolated and usable; longer or edge runs stay unusable.
    """
    valid = np.asarray(valid, bool)
    t = np.arange(len(values))
    filled = np.where(valid, values, 0.0).astype(float)
    usable = valid.copy()
    if valid.sum() == 0:
        return filled, usable
    d = np.diff(np.concatenate([[0], (~valid).astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    inner = (starts > 0) & (ends < len(values)) & (ends - starts <= max_gap)
    interp = np.interp(t, t[valid], np.asarray(values, float)[valid])
    for a, b in zip(starts[inner], ends[inner], strict=True):
        filled[a:b] = interp[a:b]
        usable[a:b] = True
    return filled, usable


def participant_faces(table: GazeTable) -> np.ndarray:
    """`[T, 5, 2]`: on each frame, the (yaw, pitch) (rad, the gaze convention) with which the
    facilitator looks at each participant's face, in seat order, zero-padded; from where the
    faces are seen on that frame (`table.face_directions`), all at one distance from the camera
    (it cancels), so people who move are followed."""
    az, el = face_directions(table)
    f, parts = table.facilitator_person, table.participants
    out = np.zeros((table.num_frames, MAX_PARTICIPANTS, 2))
    out[:, :len(parts)] = look_from(az[:, f, None], el[:, f, None], az[:, parts], el[:, parts])
    return out


def make_episodes(table: GazeTable, stride: int = 10, max_gap: int = 5,
                  length: int = EPISODE_LENGTH, require_participants: bool = True
                  ) -> tuple[Episodes, dict]:
    """Episodes starting every `stride` frames; returns `(episodes, counts)`.

    `require_participants`: True = the paper protocol (every person's gaze usable on every
    frame of an episode); False = only the facilitator's, missing participants zeroed and
    flagged per frame (module doc). `counts`: candidate, kept and dropped episodes,
    interpolated frames, long-gap frames, and `masked_participant_frames` (participant frames
    flagged missing inside the kept episodes; always 0 under the paper rule). Bad settings
    raise `UserError` naming the field (`check_episode_settings`).
    """
    check_episode_settings(stride, max_gap, length)
    parts = table.participants
    if len(parts) > MAX_PARTICIPANTS:
        raise UserError(f"{table.name}: {len(parts)} participants, at most {MAX_PARTICIPANTS}")
    t_len, p = table.num_frames, table.num_people
    yaw, pitch, usable = np.zeros((t_len, p)), np.zeros((t_len, p)), np.zeros((t_len, p), bool)
    for i in range(p):
        yaw[:, i], usable[:, i] = fill_gaps(table.yaw[:, i], table.valid[:, i], max_gap)
        pitch[:, i], _ = fill_gaps(table.pitch[:, i], table.valid[:, i], max_gap)
    gaze = np.stack([yaw, pitch], -1)  # [T, P, 2]
    f = table.facilitator_person
    vel = np.zeros((t_len, 2))
    vel[1:] = (gaze[1:, f] - gaze[:-1, f]) * table.fps
    all_ok = usable.all(axis=1) if require_participants else usable[:, f]
    # Frame t of an episode also needs frame t-1 (its velocity), except at the session start.
    need = np.concatenate([[all_ok[0]], all_ok[1:] & all_ok[:-1]])
    starts = np.arange(0, t_len - length + 1, stride)
    bad_cum = np.concatenate([[0], np.cumsum(~need)])
    keep = (bad_cum[starts + length] - bad_cum[starts]) == 0
    kept = starts[keep]
    idx = kept[:, None] + np.arange(length)[None]
    padded = np.zeros((t_len, MAX_PARTICIPANTS, 2))
    frame_ok = np.zeros((t_len, MAX_PARTICIPANTS))
    frame_ok[:, :len(parts)] = usable[:, parts]
    padded[:, :len(parts)] = gaze[:, parts] * frame_ok[:, :len(parts), None]
    mask = np.zeros(MAX_PARTICIPANTS)
    mask[:len(parts)] = 1.0
    e = len(kept)
    speaking = None
    if table.speaking is not None:  # [T, 6]: the facilitator, then the participants (padded)
        track = np.zeros((t_len, SPEAKING_DIM), np.float32)
        track[:, 0] = table.speaking[:, f]
        track[:, 1:1 + len(parts)] = table.speaking[:, parts]
        speaking = track[idx]
    faces = participant_faces(table)
    eps = Episodes(
        fac=gaze[idx, f], vel=vel[idx], participants=padded[idx],
        mask=np.broadcast_to(mask, (e, MAX_PARTICIPANTS)).copy(),
        session=np.full(e, table.name, dtype=object),
        facilitator_type=np.full(e, table.facilitator_type, dtype=object),
        start=kept.astype(np.int64), fps=table.fps, valid=frame_ok[idx], speaking=speaking,
        faces=faces[idx],
    )
    counts = {
        "candidates": int(len(starts)), "kept": int(e), "dropped": int(len(starts) - e),
        "invalid_frames": int((~table.valid).sum()),
        "interpolated_frames": int((usable & ~table.valid).sum()),
        "long_gap_frames": int((~usable).sum()),
        "masked_participant_frames": int((eps.mask[:, None, :] - eps.valid).sum()),
    }
    return eps, counts


def session_stream(table: GazeTable, max_gap: int = 5) -> SessionStream:
    """The whole session of `table` as the live facilitator sees it (`SessionStream`): gaze
    gaps of at most `max_gap` frames interpolated (longer ones flagged), participants in seat
    order, zero-padded to 5, their faces' directions per frame (`participant_faces`), present
    where a face was seen (tables without face columns: always), speech per seat (zeros when
    the table has none)."""
    check_episode_settings(1, max_gap)
    parts = table.participants
    if len(parts) > MAX_PARTICIPANTS:
        raise UserError(f"{table.name}: {len(parts)} participants, at most {MAX_PARTICIPANTS}")
    t_len = table.num_frames
    f = table.facilitator_person

    def filled(person):
        yaw, ok = fill_gaps(table.yaw[:, person], table.valid[:, person], max_gap)
        pitch, _ = fill_gaps(table.pitch[:, person], table.valid[:, person], max_gap)
        return np.stack([yaw, pitch], -1), ok

    fac, fac_ok = filled(f)
    gaze = np.zeros((t_len, MAX_PARTICIPANTS, 2))
    gaze_ok = np.zeros((t_len, MAX_PARTICIPANTS))
    present = np.zeros((t_len, MAX_PARTICIPANTS))
    for slot, person in enumerate(parts):
        g, ok = filled(person)
        gaze[:, slot], gaze_ok[:, slot] = g * ok[:, None], ok
        present[:, slot] = (np.isfinite(table.face_box[:, person, 0])
                            if table.face_box is not None else 1.0)
    speaking = np.zeros((t_len, SPEAKING_DIM))
    if table.speaking is not None:
        speaking[:, 0] = table.speaking[:, f]
        speaking[:, 1:1 + len(parts)] = table.speaking[:, parts]
    return SessionStream(name=table.name, label=table.facilitator_type, fps=table.fps, fac=fac,
                         fac_valid=fac_ok, faces=participant_faces(table), participants=gaze,
                         present=present, gaze_valid=gaze_ok, speaking=speaking,
                         person_ids=tuple(str(p) for p in parts))
