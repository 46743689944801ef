"""The sign check: do a table's angles follow the documented convention, or are yaw / pitch
flipped?

A flipped yaw (or pitch) passes every format check, and a model trains on it without complaint:
it just learns to look at the wrong person. What gives it away is the geometry of a group
conversation: people look at faces, above all at the face of whoever is talking (listeners look
at the speaker about 75 % of the time, Argyle & Cook 1976). So the check maps every valid gaze
sample to the world (`table.to_world`, the L2CS convention) under four sign hypotheses —
documented (+yaw, +pitch), yaw flipped, pitch flipped, both — and counts how often it falls on
a face:

* with speech activity (the table's `speaking` column, e.g. from an RTTM file): on frames where
  exactly one person talks, the fraction of the others' valid gaze samples whose nearest face is
  the speaker's and within `TOLERANCE_RAD` of it;
* without it: the fraction of valid samples within `TOLERANCE_RAD` of any other face.

Why speech matters: seats spaced evenly around the camera are mirror-symmetric about each
person's line to the camera, so negating yaw maps a look at the left neighbour onto the right
neighbour — still a face. Only who is looked at (the speaker, not their mirror image) tells the
two apart. Pitch: a look at a face is level, so relative to the line down to a table-top camera
it points *up* by the face's elevation above the camera; with faces at the camera's height
(elevations unknown or 0) a pitch flip is invisible to geometry and the check says so.

Faces: seat i's face is seen from the camera at azimuth `seat_azimuths_rad[i]` and elevation
`seat_elevations_rad[i]` (0 when unknown), all faces at one horizontal distance from the camera
(a round table; the distance cancels). Angles in radians, `T` frames, `P` people.

A hypothesis *wins clearly* over the documented one when its fraction is at least
`CLEAR_RATIO` × and `CLEAR_MARGIN` above the documented fraction on at least
`MIN_OBSERVATIONS` samples; `SignCheck.flipped` then names it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from data_prep.gaze.table import GazeTable
from ibc_jax import geometry
from ibc_jax.errors import UserError

# (sign of yaw, sign of pitch) applied to the table's angles, by name.
HYPOTHESES = {"documented": (1, 1), "yaw flipped": (-1, 1), "pitch flipped": (1, -1),
              "yaw and pitch flipped": (-1, -1)}
TOLERANCE_RAD = 0.35     # a look "at" a face: within 20° (half the 45° between 4-seat targets)
MIN_OBSERVATIONS = 200   # fewer samples: no verdict
CLEAR_RATIO = 1.5        # a hypothesis wins clearly: >= 1.5 × the documented fraction ...
CLEAR_MARGIN = 0.10      # ... and >= 0.10 above it
LOW_FRACTION = 0.15      # best fraction below this: the angles may be in another frame


def face_to_face_directions(seat_azimuths_rad, seat_elevations_rad=None) -> np.ndarray:
    """`[P, P, 3]` world unit directions from face i to face j (the diagonal is nan): faces at
    one horizontal distance from the camera, seen at the given azimuths / elevations (rad)."""
    az = np.asarray(seat_azimuths_rad, float)
    el = np.zeros_like(az) if seat_elevations_rad is None else np.asarray(seat_elevations_rad,
                                                                           float)
    pos = np.stack([np.sin(az), np.tan(el), np.cos(az)], -1)  # horizontal distance 1
    d = pos[None, :, :] - pos[:, None, :]
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, d / norm, np.nan)


@dataclasses.dataclass(frozen=True)
class SignCheck:
    """Result of `check_signs`. `statistic`: "looks at the speaker" or "looks at a face";
    `observations`: gaze samples counted; `fractions`: {hypothesis: fraction on target};
    `facilitator`: the same for the facilitator's samples alone; `per_person`:
    {person: (observations, {hypothesis: fraction})}; `pitch_visible`: False when the faces'
    elevations are unknown or equal to the camera's (a pitch flip cannot show)."""

    statistic: str
    observations: int
    fractions: dict
    facilitator: dict
    per_person: dict
    pitch_visible: bool

    @property
    def best(self) -> str:
        return max(self.fractions, key=lambda h: (self.fractions[h], h == "documented"))

    def _wins(self, h: str, fractions: dict, n: int) -> bool:
        f, f0 = fractions[h], fractions["documented"]
        return (n >= MIN_OBSERVATIONS and f >= CLEAR_RATIO * f0 and f >= f0 + CLEAR_MARGIN)

    @property
    def flipped(self) -> str | None:
        """The hypothesis that clearly beats the documented one (None if none does)."""
        best = self.best
        if best != "documented" and self._wins(best, self.fractions, self.observations):
            return best
        return None

    def flipped_people(self) -> list[tuple[int, str]]:
        """(person, hypothesis) for each person whose own samples clearly favour a flip."""
        out = []
        for person, (n, fr) in sorted(self.per_person.items()):
            best = max(fr, key=lambda h: (fr[h], h == "documented"))
            if best != "documented" and self._wins(best, fr, n):
                out.append((person, best))
        return out

    @property
    def conclusive(self) -> bool:
        return self.observations >= MIN_OBSERVATIONS

    def axis(self, name: str) -> str:
        """`name` ("yaw" or "pitch"): "confirmed" (the documented sign wins clearly against
        flipping it), "flipped" (flipping it wins clearly) or "undecided"."""
        fr, n = self.fractions, self.observations
        flip = f"{name} flipped"
        if self._wins(flip, fr, n):
            return "flipped"
        swapped = {"documented": fr[flip], flip: fr["documented"]}
        return "confirmed" if self._wins(flip, swapped, n) else "undecided"

    def describe(self) -> str:
        """One line: the fractions under each hypothesis and the verdict per axis."""
        fr = ", ".join(f"{h} {f:.2f}" for h, f in self.fractions.items())
        if not self.conclusive:
            return (f"sign check, {self.statistic}: {fr}: too few samples "
                    f"({self.observations} < {MIN_OBSERVATIONS}) for a verdict")
        axes = []
        for name in ("yaw", "pitch"):
            state = self.axis(name)
            why = ""
            if state == "undecided" and name == "yaw" and self.statistic == "looks at a face":
                why = " (no speech activity: mirror-symmetric seats hide a yaw flip)"
            if state == "undecided" and name == "pitch" and not self.pitch_visible:
                why = " (faces at the camera's height, or seat elevations not given)"
            axes.append(f"{name} {state}{why}")
        verdict = "; ".join(axes)
        if self.flipped:
            verdict = f"{self.flipped.upper()} wins clearly; " + verdict
        elif self.fractions[self.best] < LOW_FRACTION:
            verdict += ("; no convention puts the gaze on the faces (angles in another frame, "
                        "e.g. world azimuths, or wrong seats?)")
        return f"sign check, {self.statistic} ({self.observations} samples): {fr}: {verdict}"


def check_signs(table: GazeTable, seat_elevations_rad=None,
                tolerance_rad: float = TOLERANCE_RAD) -> SignCheck:
    """The fractions of `table`'s valid gaze samples on target under each sign hypothesis
    (module doc). `seat_elevations_rad [P]`: the faces' elevations seen from the camera
    (default: the sidecar's `seat_elevations_rad` when the table has one, else 0)."""
    if seat_elevations_rad is None:
        seat_elevations_rad = table.extra.get("seat_elevations_rad")
    p = table.num_people
    try:
        el = np.zeros(p) if seat_elevations_rad is None else np.asarray(seat_elevations_rad,
                                                                         float)
    except (TypeError, ValueError):
        el = np.array([np.nan])
    if el.shape != (p,) or not np.isfinite(el).all():
        raise UserError(f"{table.name}: seat_elevations_rad needs {p} finite values (one per "
                        f"seat), got {seat_elevations_rad!r}")
    az = np.asarray(table.seat_azimuths_rad, float)
    targets = face_to_face_directions(az, el)               # [P, P, 3]
    valid = table.valid.astype(bool)
    yaw, pitch = np.where(valid, table.yaw, 0.0), np.where(valid, table.pitch, 0.0)
    others = ~np.eye(p, dtype=bool)                          # [P, P]: j is not i
    if table.speaking is not None:
        statistic = "looks at the speaker"
        speaking = table.speaking.astype(bool)
        one = speaking.sum(1) == 1
        speaker = np.argmax(speaking, axis=1)                # [T]
        observe = valid & one[:, None] & (np.arange(p)[None, :] != speaker[:, None])
    else:
        statistic = "looks at a face"
        speaker = None
        observe = valid
    fractions, facilitator, per_person = {}, {}, {i: [int(observe[:, i].sum()), {}]
                                                 for i in range(p)}
    f = table.facilitator_person
    for name, (sy, sp) in HYPOTHESES.items():
        g = geometry.camera_gaze_to_world(sy * yaw, sp * pitch, az[None, :], el[None, :])
        ang = geometry.angle_between(g[:, :, None, :], targets[None])   # [T, P, P]
        ang = np.where(others[None], ang, np.inf)
        if speaker is None:
            hit = ang.min(-1) < tolerance_rad
        else:
            to_speaker = np.take_along_axis(ang, speaker[:, None, None].repeat(p, 1), -1)[..., 0]
            hit = (ang.argmin(-1) == speaker[:, None]) & (to_speaker < tolerance_rad)
        hit &= observe
        n = max(int(observe.sum()), 1)
        fractions[name] = float(hit.sum() / n)
        facilitator[name] = float(hit[:, f].sum() / max(int(observe[:, f].sum()), 1))
        for i in range(p):
            per_person[i][1][name] = float(hit[:, i].sum() / max(per_person[i][0], 1))
    return SignCheck(statistic, int(observe.sum()), fractions, facilitator,
                     {i: (n, fr) for i, (n, fr) in per_person.items()},
                     pitch_visible=bool(np.abs(el).max() > 0.05))
