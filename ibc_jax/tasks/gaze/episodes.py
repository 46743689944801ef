"""The gaze task's data: `Episodes`, batches of 50-frame windows of recorded sessions.

An episode is 50 consecutive frames of a session, exactly as the paper: its goal is the
facilitator's gaze at the last frame (frame 49). The action at frame k (k = 0..48) is
G_f[k + 1] − G_f[k]: 49 actions per episode; a rollout starts at frame 0 and its 49 steps end
on frame 49, where the goal is checked. `Episodes.fps` is the frame rate of the table the
episodes were cut from; velocities, the environment's control period (1 / fps) and SPARC's
sampling rate all follow it. What a policy sees of an episode is `observation`'s business.
"""

from __future__ import annotations

import dataclasses

import numpy as np

EPISODE_LENGTH = 50
MAX_PARTICIPANTS = 5
SPEAKING_DIM = 1 + MAX_PARTICIPANTS  # the facilitator, then the participants (padded)


OPTIONAL = ("valid", "speaking", "faces")  # per-frame extras a batch may lack (None)


@dataclasses.dataclass
class Episodes:
    """A batch of E episodes of one frame rate. Angles rad, rates rad/s, `fps` Hz.

    `fac [E, 50, 2]` facilitator (yaw, pitch); `vel [E, 50, 2]`; `participants [E, 50, 5, 2]`
    in seat order, zero-padded; `mask [E, 5]` participant slot present; `session [E]` names;
    `facilitator_type [E]` the facilitator's label; `start [E]` first frame index; `fps` the
    frames per second of every episode.

    Optional (None when unknown): `valid [E, 50, 5]` per-frame participant validity (1 =
    present and gaze usable on that frame, 0 = padding or missing, its gaze zeroed; None =
    `mask` on every frame); `speaking [E, 50, 6]` (0/1: the facilitator, then the
    participants, padded); `faces [E, 50, 5, 2]` the (yaw, pitch) at which the facilitator
    looks at each participant's face on each frame, in the gaze convention (from the
    recording's face directions; zero for padding).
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
    faces: np.ndarray | None = None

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
                        **{k: None if getattr(self, k) is None else getattr(self, k)[idx]
                           for k in OPTIONAL})

    @staticmethod
    def concatenate(parts: list[Episodes]) -> Episodes:
        """One batch of `parts`, which must share one frame rate (speech activity and face
        directions are kept when every part has them)."""
        rates = sorted({p.fps for p in parts})
        if len(rates) != 1:
            raise ValueError(f"cannot concatenate episodes of different frame rates {rates}")
        valid = (np.concatenate([p.frame_mask for p in parts])
                 if any(p.valid is not None for p in parts) else None)
        joined = {k: np.concatenate([getattr(p, k) for p in parts])
                  if all(getattr(p, k) is not None for p in parts) else None
                  for k in ("speaking", "faces")}
        return Episodes(**{k: np.concatenate([getattr(p, k) for p in parts])
                           for k in Episodes.ARRAYS}, fps=rates[0], valid=valid, **joined)
