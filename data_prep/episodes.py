"""Episodes of the gaze task, exactly as the paper: 50 frames from t, goal = facilitator gaze at
t + 49, and the (observation, action) pairs the agents train on.

Per frame k of an episode the observation is (`FRAME_OBS_DIM` = 21 values):

    [fac_yaw, fac_pitch,                       facilitator gaze G_f (rad)
     vel_yaw, vel_pitch,                       (G_f[t] - G_f[t-1]) * fps (rad/s); 0 on a session's
                                               first frame
     goal_yaw, goal_pitch,                     G_f at the episode's last frame
     p1_yaw, p1_pitch, ..., p5_yaw, p5_pitch,  participants in seat order, zero-padded to 5
     m1, ..., m5]                              1 = participant present and its gaze usable
                                               on this frame (4 people: 1,1,1,0,0)

Padding to 5 participants lets 4- and 6-person sessions share one model (and one obs_dim).
The action at frame k (k = 0..48) is G_f[k + 1] - G_f[k]: 49 actions per 50-frame episode; the
rollout starts at frame 0 and its 49 steps end on frame 49, where the goal is checked.
Training pairs stack a history of 2 frames, [obs[k-1], obs[k]] (obs[0] tiled at k = 0).

Missing data: gaps of at most `max_gap` invalid frames between valid ones are linearly
interpolated. What else happens is the `require_participants` rule of `make_episodes`:
  * True (default; the paper protocol, what `make run` uses): episodes touching a longer gap
    (or a gap at the session's edge) of anyone are dropped, so m1..m5 are constant in an episode;
  * False (for real recordings, where faces drop out): only a long gap in the facilitator's gaze
    drops an episode; a participant missing beyond `max_gap` is zeroed on those frames and
    flagged 0 in that frame's mask (`Episodes.valid`, the per-frame mask).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from data_prep.gaze_table import GazeTable

EPISODE_LENGTH = 50
MAX_PARTICIPANTS = 5
FRAME_OBS_DIM = 6 + 3 * MAX_PARTICIPANTS
HISTORY = 2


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


@dataclasses.dataclass
class Episodes:
    """A batch of E episodes. Angles rad, rates rad/s.

    `fac [E, 50, 2]` facilitator (yaw, pitch); `vel [E, 50, 2]`; `participants [E, 50, 5, 2]`;
    `mask [E, 5]` participant slot present; `session [E]` names; `facilitator_type [E]`;
    `start [E]` first frame index; `valid [E, 50, 5]` (optional, None = `mask` on every frame)
    per-frame participant validity: 1 = present and gaze usable on that frame, 0 = padding or
    missing (its gaze is zeroed).
    """

    fac: np.ndarray
    vel: np.ndarray
    participants: np.ndarray
    mask: np.ndarray
    session: np.ndarray
    facilitator_type: np.ndarray
    start: np.ndarray
    valid: np.ndarray | None = None

    def __len__(self):
        return len(self.fac)

    @property
    def goal(self) -> np.ndarray:
        return self.fac[:, -1]

    @property
    def frame_mask(self) -> np.ndarray:
        """`[E, 50, 5]`: the per-frame participant mask the observation carries."""
        if self.valid is not None:
            return self.valid
        return np.broadcast_to(self.mask[:, None, :], self.participants.shape[:-1])

    @property
    def actions(self) -> np.ndarray:
        """`[E, 49, 2]`: change of the facilitator's gaze between consecutive frames."""
        return np.diff(self.fac, axis=1)

    def take(self, idx) -> Episodes:
        return Episodes(**{f.name: None if getattr(self, f.name) is None
                           else getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    @staticmethod
    def concatenate(parts: list[Episodes]) -> Episodes:
        out = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
               for f in dataclasses.fields(Episodes) if f.name != "valid"}
        if any(p.valid is not None for p in parts):
            out["valid"] = np.concatenate([p.frame_mask for p in parts])
        return Episodes(**out)


def make_episodes(table: GazeTable, stride: int = 10, max_gap: int = 5,
                  length: int = EPISODE_LENGTH, require_participants: bool = True
                  ) -> tuple[Episodes, dict]:
    """Episodes starting every `stride` frames; returns `(episodes, counts)`.

    `require_participants`: True = the paper protocol (every person's gaze usable on every
    frame of an episode); False = only the facilitator's, missing participants zeroed and
    flagged per frame (module doc). `counts`: candidate, kept and dropped episodes,
    interpolated frames, long-gap frames, and `masked_participant_frames` (participant frames
    flagged missing inside the kept episodes; always 0 under the paper rule).
    """
    if stride < 1 or length < 2:
        raise ValueError(f"stride must be >= 1 and length >= 2, got {stride}, {length}")
    parts = table.participants
    if len(parts) > MAX_PARTICIPANTS:
        raise ValueError(f"{table.name}: {len(parts)} participants, at most {MAX_PARTICIPANTS}")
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
    eps = Episodes(
        fac=gaze[idx, f], vel=vel[idx], participants=padded[idx],
        mask=np.broadcast_to(mask, (e, MAX_PARTICIPANTS)).copy(),
        session=np.full(e, table.name, dtype=object),
        facilitator_type=np.full(e, table.facilitator_type, dtype=object),
        start=kept.astype(np.int64), valid=frame_ok[idx],
    )
    counts = {
        "candidates": int(len(starts)), "kept": int(e), "dropped": int(len(starts) - e),
        "invalid_frames": int((~table.valid).sum()),
        "interpolated_frames": int((usable & ~table.valid).sum()),
        "long_gap_frames": int((~usable).sum()),
        "masked_participant_frames": int((eps.mask[:, None, :] - eps.valid).sum()),
    }
    return eps, counts


def frame_observations(fac, vel, goal, participants, mask, xp=np, time_left=None):
    """Per-frame observation `[..., K, 21]` from `fac [..., K, 2]`, `vel [..., K, 2]`,
    `goal [..., 2]`, `participants [..., K, 5, 2]`, `mask [..., 5]` (one per episode) or
    `[..., K, 5]` (per frame); `xp`: numpy or jax.numpy.

    `time_left [..., K, 1]` (optional, an ablation outside the paper's observation): the
    fraction of the episode still to go, (49 - k) / 49, appended as a 22nd value."""
    k = fac.shape[-2]
    goal_k = xp.broadcast_to(goal[..., None, :], fac.shape[:-1] + (2,))
    flat_p = participants.reshape(participants.shape[:-2] + (2 * MAX_PARTICIPANTS,))
    per_frame = mask.ndim == fac.ndim
    mask_k = xp.broadcast_to(mask if per_frame else mask[..., None, :],
                             fac.shape[:-2] + (k, MAX_PARTICIPANTS))
    parts = [fac, vel, goal_k, flat_p, mask_k]
    if time_left is not None:
        parts.append(xp.broadcast_to(time_left, fac.shape[:-1] + (1,)))
    return xp.concatenate(parts, axis=-1)


def time_left(length: int = EPISODE_LENGTH) -> np.ndarray:
    """`[length, 1]`: (length - 1 - k) / (length - 1)."""
    return ((length - 1 - np.arange(length)) / (length - 1))[:, None]


def episode_observations(eps: Episodes, time_feature: bool = False) -> np.ndarray:
    """`[E, 50, 21]` (22 with `time_feature`) frame observations of the recorded episodes."""
    tl = time_left(eps.fac.shape[1]) if time_feature else None
    return frame_observations(eps.fac, eps.vel, eps.goal, eps.participants, eps.frame_mask,
                              time_left=tl)


def stack_history(frame_obs: np.ndarray) -> np.ndarray:
    """`[E, K, D]` → `[E, K, 2D]`: [obs[k-1], obs[k]], obs[0] tiled at k = 0."""
    prev = np.concatenate([frame_obs[:, :1], frame_obs[:, :-1]], axis=1)
    return np.concatenate([prev, frame_obs], axis=-1)


def training_pairs(eps: Episodes, time_feature: bool = False) -> dict[str, np.ndarray]:
    """Flattened `{"observation": [E*49, 42], "action": [E*49, 2]}` (float32; 44 values with
    `time_feature`)."""
    obs = stack_history(episode_observations(eps, time_feature))[:, :-1]
    act = eps.actions
    return {"observation": obs.reshape(-1, obs.shape[-1]).astype(np.float32),
            "action": act.reshape(-1, 2).astype(np.float32)}
