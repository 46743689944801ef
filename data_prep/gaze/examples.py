"""One episode as a TFDS example: the one definition the shard writers share.

`session_examples(corpus, name, settings)` cuts the gaze table `<corpus>/<name>.csv` into
episodes (`data_prep.gaze.windows.make_episodes`) and yields `(key, example)` pairs in the
feature layout of `data_prep.gaze.tfds.GazeFacilitation` (directions in radians, velocities in
rad/s, 50 frames, participants padded to 5). The in-process builder (`data_prep.gaze.tfds`) and
the Beam workers (`data_prep.gaze.beam`) both call it; it needs NumPy only.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from data_prep.gaze.table import read_table
from data_prep.gaze.windows import make_episodes
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH, SPEAKING_DIM


@dataclasses.dataclass(frozen=True)
class EpisodeSettings:
    """How a table is cut into episodes (`make_episodes`): every `stride` frames, gaps of at most
    `max_gap` frames interpolated, and the episode rule."""

    stride: int
    max_gap: int
    require_participants: bool


def session_examples(corpus: str, name: str, settings: EpisodeSettings):
    """(key `<session>_<start:06d>`, example) for every episode of table `<corpus>/<name>.csv`:
    `fac`, `vel`, `speaking`, `faces`, `participants` [50, …] float32; `mask` [5], `valid`
    [50, 5] float32; `session`, `facilitator_type`, `start` (frame), `fps` (Hz) and
    `speaking_known` (False: `speaking` is zeros)."""
    table = read_table(os.path.join(corpus, f"{name}.csv"))
    eps, _ = make_episodes(table, stride=settings.stride, max_gap=settings.max_gap,
                           require_participants=settings.require_participants)
    frame_mask = eps.frame_mask
    known = eps.speaking is not None
    for i in range(len(eps)):
        yield f"{name}_{int(eps.start[i]):06d}", {
            "fac": eps.fac[i].astype(np.float32),
            "vel": eps.vel[i].astype(np.float32),
            "participants": eps.participants[i].astype(np.float32),
            "mask": eps.mask[i].astype(np.float32),
            "valid": frame_mask[i].astype(np.float32),
            "session": name,
            "facilitator_type": table.facilitator_type,
            "start": int(eps.start[i]),
            "fps": float(eps.fps),
            "speaking": (eps.speaking[i] if known else
                         np.zeros((EPISODE_LENGTH, SPEAKING_DIM))).astype(np.float32),
            "speaking_known": known,
            "faces": eps.faces[i].astype(np.float32),
        }
