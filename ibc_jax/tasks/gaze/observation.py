"""What a gaze policy sees: the per-frame observation as named fields, and its history.

Per frame k the observation is a flat vector laid out by `ObservationLayout` (units: rad,
rad/s, 0/1):

| field | size | meaning |
|---|---|---|
| `gaze` | 2 | the facilitator's gaze G_f[k] (yaw, pitch) |
| `velocity` | 2 | (G_f[k] − G_f[k−1]) · fps; 0 on a session's first frame |
| `goal` | 2 | G_f at the episode's last frame |
| `participants` | 10 | every participant's (yaw, pitch) in seat order, zero-padded to 5 |
| `mask` | 5 | 1 = that participant is present and its gaze usable on frame k |
| `time_to_go` | 1 | optional cue: the fraction of the episode still to go, (49 − k) / 49 |
| `speaking` | 6 | optional cue: speech per seat, the facilitator first, then the participants |
| `speech_age` | 1 | optional causal cue: frames since the speaker last changed in the episode, / 49 |
| `faces` | 20 | optional cue: each face's (yaw, pitch) from the goal, then from the start (rad; 0: unseen) |

Padding to 5 participants lets 4- and 6-person sessions share one model (one `dim`). A policy
sees the last `HISTORY` = 2 frames concatenated, [obs[k−1], obs[k]] (obs[0] tiled at k = 0).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze.episodes import MAX_PARTICIPANTS, SPEAKING_DIM, Episodes

HISTORY = 2
_BASE_FIELDS = (("gaze", 2), ("velocity", 2), ("goal", 2),
                ("participants", 2 * MAX_PARTICIPANTS), ("mask", MAX_PARTICIPANTS))
FRAME_OBS_DIM = sum(n for _, n in _BASE_FIELDS)  # 21: the paper's observation
FACES_DIM = 4 * MAX_PARTICIPANTS  # each face from the goal, then from the start


class FieldLayout:
    """Named fields of one flat vector: `fields` ((name, size), … in order) and `what` (for
    messages) come from the subclass; `dim`, `slice(name)`, `get(x, name)` follow from them."""

    what = "vector"

    @property
    def dim(self) -> int:
        """Values in the vector."""
        return sum(n for _, n in self.fields)

    def slice(self, name: str) -> slice:
        """Where field `name` sits in the vector."""
        start = 0
        for field, size in self.fields:
            if field == name:
                return slice(start, start + size)
            start += size
        raise KeyError(f"{self.what} has no field {name!r}; fields: "
                       f"{[f for f, _ in self.fields]}")

    def get(self, x, name: str):
        """Field `name` of vectors `x [..., dim]` (numpy or jax)."""
        return x[..., self.slice(name)]


@dataclasses.dataclass(frozen=True)
class ObservationLayout(FieldLayout):
    """The frame observation's fields (module table); `time_to_go`, `speaking`, `speech_age`,
    `faces`: the cues. `dim`: values per frame, 21, + 1 with `time_to_go`, + 6 with `speaking`,
    + 1 with `speech_age`, + 20 with `faces`."""

    time_to_go: bool = False
    speaking: bool = False
    speech_age: bool = False
    faces: bool = False
    what = "observation"

    @property
    def fields(self) -> tuple[tuple[str, int], ...]:
        return _BASE_FIELDS + ((("time_to_go", 1),) if self.time_to_go else ()) + (
            (("speaking", SPEAKING_DIM),) if self.speaking else ()) + (
            (("speech_age", 1),) if self.speech_age else ()) + (
            (("faces", FACES_DIM),) if self.faces else ())

    def latest(self, history, name: str):
        """Field `name` of the newest frame of a history `[..., HISTORY * dim]`."""
        return self.get(history[..., -self.dim:], name)


def face_offsets(faces, mask, goal, start, xp=np):
    """The `faces` cue `[..., K, 20]`: each face's (yaw, pitch) `faces [..., K, 5, 2]` minus the
    goal `[..., 2]`, then minus the start `[..., 2]` (rad), zero where `mask [..., K, 5]` is 0
    (padding, or a face not seen on that frame)."""
    m = xp.asarray(mask, faces.dtype)[..., None]
    to_goal = (faces - goal[..., None, None, :]) * m
    to_start = (faces - start[..., None, None, :]) * m
    flat = lambda a: a.reshape(a.shape[:-2] + (2 * MAX_PARTICIPANTS,))
    return xp.concatenate([flat(to_goal), flat(to_start)], axis=-1)


def frame_observations(fac, vel, goal, participants, mask, xp=np, time_to_go=None,
                       speaking=None, speech_age=None, faces=None):
    """Per-frame observations `[..., K, dim]` (layout order) from `fac [..., K, 2]`,
    `vel [..., K, 2]`, `goal [..., 2]`, `participants [..., K, 5, 2]`, `mask [..., 5]` (per
    episode) or `[..., K, 5]` (per frame), and the optional cues `time_to_go [..., K, 1]`,
    `speaking [..., K, 6]`, `speech_age [..., K, 1]`, `faces [..., K, 20]` (`face_offsets`);
    `xp`: numpy or jax.numpy."""
    k = fac.shape[-2]
    goal_k = xp.broadcast_to(goal[..., None, :], fac.shape[:-1] + (2,))
    flat_p = participants.reshape(participants.shape[:-2] + (2 * MAX_PARTICIPANTS,))
    per_frame = mask.ndim == fac.ndim
    mask_k = xp.broadcast_to(mask if per_frame else mask[..., None, :],
                             fac.shape[:-2] + (k, MAX_PARTICIPANTS))
    parts = [fac, vel, goal_k, flat_p, mask_k]
    if time_to_go is not None:
        parts.append(xp.broadcast_to(time_to_go, fac.shape[:-1] + (1,)))
    if speaking is not None:
        parts.append(xp.asarray(speaking, fac.dtype))
    if speech_age is not None:
        parts.append(xp.asarray(speech_age, fac.dtype))
    if faces is not None:
        parts.append(xp.asarray(faces, fac.dtype))
    return xp.concatenate(parts, axis=-1)


def speech_age_fraction(speaking, k, last: int, xp=np):
    """The `speech_age` cue at frame(s) `k`: (k − the last frame j ≤ k on which the speaking
    track `speaking [..., K, 6]` differs from frame j − 1, or 0 if none) / `last` — frames since
    the speaker last changed inside the episode, in episode lengths (causal: frames ≤ k only).
    `k`: an int / 0-d array (→ `[...]`) or `[K]` (→ `[..., K]`); numpy or jax."""
    s = xp.asarray(speaking)
    changed = xp.any(s[..., 1:, :] != s[..., :-1, :], axis=-1)          # [..., K - 1]
    frames = xp.arange(1, s.shape[-2])                                  # change at frame j
    k = xp.asarray(k)
    upto = frames <= k[..., None] if k.ndim else frames <= k            # [K, K - 1] or [K - 1]
    if k.ndim:
        last_change = xp.max(xp.where(changed[..., None, :] & upto, frames, 0), axis=-1)
    else:
        last_change = xp.max(xp.where(changed & upto, frames, 0), axis=-1)
    return (k - last_change) / last


def time_to_go_fraction(k, last: int):
    """(last − k) / last: the fraction of an episode of `last + 1` frames still to go at frame
    `k` (numpy or jax; 1 at frame 0, 0 at the last frame)."""
    return (last - k) / last


def episode_observations(eps: Episodes, layout: ObservationLayout = ObservationLayout()
                         ) -> np.ndarray:
    """`[E, 50, layout.dim]` frame observations of the recorded episodes; the `speaking` cue
    needs episodes with speech activity (`Episodes.speaking`)."""
    length = eps.fac.shape[1]
    ttg = (time_to_go_fraction(np.arange(length), length - 1)[:, None]
           if layout.time_to_go else None)
    if layout.speaking and eps.speaking is None:
        raise UserError("the speaking cue needs episodes with speech activity: the gaze tables "
                        "have no 'speaking' column (add one from an RTTM file with "
                        "data_prep.gaze.rttm.add_rttm)")
    if layout.speech_age and eps.speaking is None:
        raise UserError("the speech_age cue needs episodes with speech activity")
    age = (speech_age_fraction(eps.speaking, np.arange(length), length - 1)[..., None]
           if layout.speech_age else None)
    if layout.faces and eps.faces is None:
        raise UserError("the faces cue needs episodes with face directions (Episodes.faces: "
                        "shards of version 1.4.0 or later)")
    faces = (face_offsets(eps.faces, eps.frame_mask, eps.goal, eps.fac[:, 0])
             if layout.faces else None)
    return frame_observations(eps.fac, eps.vel, eps.goal, eps.participants, eps.frame_mask,
                              time_to_go=ttg,
                              speaking=eps.speaking if layout.speaking else None,
                              speech_age=age, faces=faces)


def stack_history(frame_obs: np.ndarray) -> np.ndarray:
    """`[E, K, D]` → `[E, K, HISTORY · D]`: [obs[k−1], obs[k]], obs[0] tiled at k = 0."""
    k = frame_obs.shape[1]
    idx = np.clip(np.arange(k)[:, None] + np.arange(1 - HISTORY, 1)[None], 0, None)  # [K, H]
    return np.concatenate([frame_obs[:, idx[:, h]] for h in range(HISTORY)], axis=-1)
