"""A whole recorded session as the live facilitator sees it: what a robot observes on every
frame (the participants' faces, their gaze, who speaks) beside the human facilitator's own gaze,
the reference the robot is judged against.

`SessionStream` holds one session's per-frame arrays (the 50-frame `Episodes` are windows of
the same data); `data_prep.gaze.windows.session_stream` builds it from a gaze table. Angles are
(yaw, pitch) in rad in the facilitator's gaze convention (relative to the line from the
facilitator's face to the 360° camera at the table's centre: (0, 0) = looking at the centre).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ibc_jax.tasks.gaze.episodes import MAX_PARTICIPANTS, SPEAKING_DIM


@dataclasses.dataclass
class SessionStream:
    """One session, frames `[T]` at `fps` Hz.

    `fac [T, 2]` the human facilitator's gaze (short gaps interpolated), `fac_valid [T]` where it
    is usable; `faces [T, 5, 2]` where the facilitator looks to look at each participant's face
    (seat order, zero-padded); `participants [T, 5, 2]` the participants' gaze (zero where
    missing), `present [T, 5]` 1 where a participant is there (its face known), `gaze_valid
    [T, 5]` 1 where its gaze is usable; `speaking [T, 6]` 0/1, the facilitator first, then the
    participants (padded); `person_ids` the participants' ids in slot order."""

    name: str
    label: str
    fps: float
    fac: np.ndarray
    fac_valid: np.ndarray
    faces: np.ndarray
    participants: np.ndarray
    present: np.ndarray
    gaze_valid: np.ndarray
    speaking: np.ndarray
    person_ids: tuple = ()

    def __post_init__(self):
        t = len(self.fac)
        shapes = {"fac": (t, 2), "fac_valid": (t,), "faces": (t, MAX_PARTICIPANTS, 2),
                  "participants": (t, MAX_PARTICIPANTS, 2), "present": (t, MAX_PARTICIPANTS),
                  "gaze_valid": (t, MAX_PARTICIPANTS), "speaking": (t, SPEAKING_DIM)}
        for field, shape in shapes.items():
            if np.shape(getattr(self, field)) != shape:
                raise ValueError(f"SessionStream.{field} must be {shape}, got "
                                 f"{np.shape(getattr(self, field))}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"SessionStream.fps must be a positive frame rate, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return len(self.fac)

    def window(self, start: int, stop: int) -> SessionStream:
        """Frames `[start, stop)` as a stream of their own."""
        cut = lambda x: x[start:stop]
        return dataclasses.replace(self, **{f: cut(getattr(self, f)) for f in (
            "fac", "fac_valid", "faces", "participants", "present", "gaze_valid", "speaking")})
