"""Episodes of the gaze task and the observation layout the policies see.

An episode is 50 consecutive frames of a session, exactly as the paper: its goal is the
facilitator's gaze at the last frame (frame 49). Per frame k the observation is
(`FRAME_OBS_DIM` = 21 values):

    [fac_yaw, fac_pitch,                       facilitator gaze G_f (rad)
     vel_yaw, vel_pitch,                       (G_f[t] - G_f[t-1]) * fps (rad/s); 0 on a session's
                                               first frame
     goal_yaw, goal_pitch,                     G_f at the episode's last frame
     p1_yaw, p1_pitch, ..., p5_yaw, p5_pitch,  participants in seat order, zero-padded to 5
     m1, ..., m5]                              1 = participant present (4 people: 1,1,1,0,0)

Two optional cues (outside the paper's observation, each switchable) are appended in this
order: `time_to_go`, the fraction of the episode still to go, (49 - k) / 49 (1 value), and
`speaking`, the speech activity of every seat at frame k, the facilitator first, then the
participants in seat order, zero-padded to 5 (`SPEAKING_DIM` = 6 values, 0/1).

Padding to 5 participants lets 4- and 6-person sessions share one model (and one obs_dim).
The action at frame k (k = 0..48) is G_f[k + 1] - G_f[k]: 49 actions per 50-frame episode; a
rollout starts at frame 0 and its 49 steps end on frame 49, where the goal is checked. The policy
sees a history of `HISTORY` = 2 frames, [obs[k-1], obs[k]] (obs[0] tiled at k = 0): 42 values.

`Episodes.fps` is the frame rate of the table the episodes were cut from; velocities, the
environment's control period (1 / fps) and SPARC's sampling rate all follow it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ibc_jax.errors import UserError

EPISODE_LENGTH = 50
MAX_PARTICIPANTS = 5
FRAME_OBS_DIM = 6 + 3 * MAX_PARTICIPANTS
SPEAKING_DIM = 1 + MAX_PARTICIPANTS  # the facilitator, then the participants (padded)
HISTORY = 2


@dataclasses.dataclass
class Episodes:
    """A batch of E episodes of one frame rate. Angles rad, rates rad/s, `fps` Hz.

    `fac [E, 50, 2]` facilitator (yaw, pitch); `vel [E, 50, 2]`; `participants [E, 50, 5, 2]`;
    `mask [E, 5]` participant slot present; `session [E]` names; `facilitator_type [E]`;
    `start [E]` first frame index; `fps` the frames per second of every episode; `valid
    [E, 50, 5]` (optional, None = `mask` on every frame) per-frame participant validity: 1 =
    present and gaze usable on that frame, 0 = padding or missing (its gaze is zeroed);
    `speaking [E, 50, 6]` (0/1: the facilitator, then the participants, padded) or None when
    the tables carry no speech activity.
    """

    fac: np.ndarray
    vel: np.ndarray
    participants: np.ndarray
    mask: np.ndarray
    session: np.ndarray
    facilitator_type: np.ndarray
    start: np.ndarray
    fps: float
    valid: np.ndarray | None = None
    speaking: np.ndarray | None = None

    ARRAYS = ("fac", "vel", "participants", "mask", "session", "facilitator_type", "start")

    def __post_init__(self):
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"Episodes.fps must be a positive frame rate, got {self.fps}")
        self.fps = float(self.fps)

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
        """`[E, 49, 2]`: change of the facilitator's gaze between consecutive frames (rad)."""
        return np.diff(self.fac, axis=1)

    def take(self, idx) -> Episodes:
        return Episodes(**{k: getattr(self, k)[idx] for k in self.ARRAYS}, fps=self.fps,
                        valid=None if self.valid is None else self.valid[idx],
                        speaking=None if self.speaking is None else self.speaking[idx])

    @staticmethod
    def concatenate(parts: list[Episodes]) -> Episodes:
        """One batch of `parts`, which must share one frame rate (speech activity is kept
        when every part has it)."""
        rates = sorted({p.fps for p in parts})
        if len(rates) != 1:
            raise ValueError(f"cannot concatenate episodes of different frame rates {rates}")
        valid = (np.concatenate([p.frame_mask for p in parts])
                 if any(p.valid is not None for p in parts) else None)
        known = all(p.speaking is not None for p in parts)
        return Episodes(**{k: np.concatenate([getattr(p, k) for p in parts])
                           for k in Episodes.ARRAYS}, fps=rates[0], valid=valid,
                        speaking=np.concatenate([p.speaking for p in parts]) if known else None)


def frame_observations(fac, vel, goal, participants, mask, xp=np, time_to_go=None,
                       speaking=None):
    """Per-frame observation `[..., K, 21 (+1) (+6)]` from `fac [..., K, 2]`, `vel [..., K, 2]`,
    `goal [..., 2]`, `participants [..., K, 5, 2]`, `mask [..., 5]` (one per episode) or
    `[..., K, 5]` (per frame); `xp`: numpy or jax.numpy.

    Optional cues, appended in this order: `time_to_go [..., K, 1]`, the fraction of the
    episode still to go (see `time_to_go_fraction`); `speaking [..., K, 6]` (0/1)."""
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
    return xp.concatenate(parts, axis=-1)


def frame_obs_dim(time_to_go: bool = False, speaking: bool = False) -> int:
    """Values per frame: 21, + 1 with the time-to-go cue, + 6 with the speaking cue."""
    return FRAME_OBS_DIM + int(time_to_go) + SPEAKING_DIM * int(speaking)


def time_to_go_fraction(k, last: int):
    """(last - k) / last: the fraction of an episode of `last + 1` frames still to go at frame
    `k` (numpy or jax array; 1 at frame 0, 0 at the last frame)."""
    return (last - k) / last


def episode_observations(eps: Episodes, time_to_go: bool = False,
                         speaking: bool = False) -> np.ndarray:
    """`[E, 50, frame_obs_dim(time_to_go, speaking)]` frame observations of the recorded
    episodes; `speaking` needs episodes with speech activity (`Episodes.speaking`)."""
    length = eps.fac.shape[1]
    ttg = time_to_go_fraction(np.arange(length), length - 1)[:, None] if time_to_go else None
    if speaking and eps.speaking is None:
        raise UserError("the speaking cue needs episodes with speech activity: the gaze tables "
                        "have no 'speaking' column (add one from an RTTM file with "
                        "data_prep.gaze.importers.add_rttm)")
    return frame_observations(eps.fac, eps.vel, eps.goal, eps.participants, eps.frame_mask,
                              time_to_go=ttg, speaking=eps.speaking if speaking else None)


def stack_history(frame_obs: np.ndarray) -> np.ndarray:
    """`[E, K, D]` → `[E, K, HISTORY * D]`: [obs[k-1], obs[k]], obs[0] tiled at k = 0."""
    k = frame_obs.shape[1]
    idx = np.clip(np.arange(k)[:, None] + np.arange(1 - HISTORY, 1)[None], 0, None)  # [K, H]
    return np.concatenate([frame_obs[:, idx[:, h]] for h in range(HISTORY)], axis=-1)


def training_pairs(eps: Episodes, time_to_go: bool = False) -> dict[str, np.ndarray]:
    """Flattened `{"observation": [E*49, 42], "action": [E*49, 2]}` (float32; 44 values with
    `time_to_go`)."""
    obs = stack_history(episode_observations(eps, time_to_go))[:, :-1]
    act = eps.actions
    return {"observation": obs.reshape(-1, obs.shape[-1]).astype(np.float32),
            "action": act.reshape(-1, 2).astype(np.float32)}
