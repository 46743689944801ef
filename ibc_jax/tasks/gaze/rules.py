"""Scripted selectors for the live facilitator (`live.Selector`): the rules a learned one must
beat. Each reads the live features (`live.LIVE_LAYOUT`) and proposes a fixation target
(yaw, pitch, rad); the executor of `live.tick` moves the head there as it moves for any
selector.

* `current_speaker`: a participant who has spoken for at least `reaction_s` is looked at (the
  one who started last, if several); when no participant speaks, the `away` point (e.g. the
  table, where the human looks when looking at nobody); while a new speaker's first
  `reaction_s` runs, the head holds;
* `last_speaker`: the same, but with no participant speaking it stays on the last one looked at;
* `random_dwell`: dwell times drawn from the human's (`dwell_s` samples), each fixation on a
  present participant's face chosen at random, or `away` with probability `away_fraction`.

`RuleParams` holds what the rules are fitted to (from a facilitator's training sessions:
`fit_rule_params`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.live import LIVE_LAYOUT, Selector
from ibc_jax.tasks.gaze.session import SessionStream
from ibc_jax.tasks.gaze.teacher import fixation_targets

RULES = ("current_speaker", "last_speaker", "random_dwell")


@struct.dataclass
class RuleParams:
    """`away [2]` (rad), `away_fraction`, `dwell_s [N]` samples of the human's dwell times (s),
    `reaction_s` (s a speaker must have spoken before a rule turns to them), `fps`."""

    away: jnp.ndarray
    away_fraction: jnp.ndarray
    dwell_s: jnp.ndarray
    reaction_s: float = struct.field(pytree_node=False, default=0.3)
    fps: float = struct.field(pytree_node=False, default=30.0)


def fit_rule_params(streams: list[SessionStream], lookahead_frames: int = 3,
                    reaction_s: float = 0.3) -> RuleParams:
    """What the human facilitator of `streams` does when it looks at nobody: the median of its
    fixations away from every face (`away`), how often (`away_fraction`), and its dwell times
    (`metrics.shift_runs` over the usable frames)."""
    away, on_face, dwell = [], [], []
    for s in streams:
        target = fixation_targets(s, lookahead_frames)
        who = metrics.looked_at(target, s.faces, s.present > 0)
        ok = s.fac_valid.astype(bool)
        away.append(target[ok & (who < 0)])
        on_face.append(who[ok] >= 0)
        starts, ends, moving, usable = metrics.shift_runs(s.fac, s.fps, ok)
        for a, b, m in zip(starts, ends, moving, strict=True):
            if not m and usable[a:b].all() and a > 0 and b < len(usable):
                dwell.append((b - a) / s.fps)
    away = np.concatenate(away)
    frac = 1.0 - float(np.mean(np.concatenate(on_face)))
    return RuleParams(away=jnp.asarray(np.median(away, 0) if len(away) else np.zeros(2),
                                       jnp.float32),
                      away_fraction=jnp.float32(frac),
                      dwell_s=jnp.asarray(np.asarray(dwell if dwell else [1.0], np.float32)),
                      reaction_s=reaction_s, fps=float(streams[0].fps))


def _speaker_face(params: RuleParams, feat):
    """`(face [2] of the participant who started speaking last among those speaking for at
    least reaction_s, whether there is one, whether any participant speaks at all)`."""
    speaking = (LIVE_LAYOUT.get(feat, "speaking")[1:] > 0) & (
        LIVE_LAYOUT.get(feat, "present") > 0)
    since = LIVE_LAYOUT.get(feat, "since_change")[1:]
    ready = speaking & (since >= params.reaction_s)
    slot = jnp.argmin(jnp.where(ready, since, jnp.inf))
    faces = LIVE_LAYOUT.get(feat, "faces").reshape(-1, 2)
    return faces[slot], ready.any(), speaking.any()


def current_speaker(params: RuleParams) -> Selector:
    def propose(carry, feat, key):
        face, ready, speaking = _speaker_face(params, feat)
        here = LIVE_LAYOUT.get(feat, "gaze")
        return jnp.where(ready, face, jnp.where(speaking, here, params.away)), carry

    return Selector(init=lambda key, feat: jnp.zeros((), jnp.int32), propose=propose)


def last_speaker(params: RuleParams) -> Selector:
    def propose(last, feat, key):
        face, ready, _ = _speaker_face(params, feat)
        target = jnp.where(ready, face, last)
        return target, target

    return Selector(init=lambda key, feat: LIVE_LAYOUT.get(feat, "gaze"), propose=propose)


def random_dwell(params: RuleParams) -> Selector:
    """Carry: `(target [2], frames left on it)`; a new draw when the time is up."""

    def draw(feat, key):
        k_dwell, k_away, k_who = jax.random.split(key, 3)
        dwell = jax.random.choice(k_dwell, params.dwell_s) * params.fps
        present = LIVE_LAYOUT.get(feat, "present") > 0
        faces = LIVE_LAYOUT.get(feat, "faces").reshape(-1, 2)
        slot = jax.random.categorical(k_who, jnp.where(present, 0.0, -jnp.inf))
        away = jax.random.uniform(k_away) < params.away_fraction
        return jnp.where(away | ~present.any(), params.away, faces[slot]), dwell

    def propose(carry, feat, key):
        target, left = carry
        new_target, new_left = draw(feat, key)
        due = left <= 0
        target = jnp.where(due, new_target, target)
        left = jnp.where(due, new_left, left) - 1.0
        return target, (target, left)

    return Selector(init=lambda key, feat: (LIVE_LAYOUT.get(feat, "gaze"), jnp.float32(0.0)),
                    propose=propose)


def rule_selector(name: str):
    """`params -> Selector` for the rule `name` (one of `RULES`)."""
    return {"current_speaker": current_speaker, "last_speaker": last_speaker,
            "random_dwell": random_dwell}[name]
