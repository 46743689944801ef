"""Scripted reference policies: what knowing only an episode's start and goal buys.

Each maps the recorded facilitator gaze `fac [E, K, 2]` (rad; only its first and last frames
are used) to a trajectory `[E, K, 2]`. They are the rows a learned policy must beat: a policy
earns its place by knowing *when* the human shifts, which none of these does.
"""

from __future__ import annotations

import numpy as np


def _ends(fac):
    fac = np.asarray(fac, float)
    return fac[:, :1], fac[:, -1:], np.linspace(0.0, 1.0, fac.shape[1])[None, :, None]


def hold(fac):
    """Never move: the start gaze on every frame."""
    x0, _, tt = _ends(fac)
    return np.broadcast_to(x0, x0.shape[:1] + tt.shape[1:2] + x0.shape[2:]).copy()


def jump(fac):
    """At the goal from frame 1 on."""
    x0, goal, tt = _ends(fac)
    return np.where(tt > 0, goal, x0)


def ramp(fac):
    """A straight line from start to goal over the episode."""
    x0, goal, tt = _ends(fac)
    return x0 + (goal - x0) * tt


def min_jerk(fac):
    """The minimum-jerk movement start → goal over the whole episode,
    x(τ) = x0 + (goal − x0)(10τ³ − 15τ⁴ + 6τ⁵)."""
    x0, goal, tt = _ends(fac)
    return x0 + (goal - x0) * (tt ** 3 * (10 - 15 * tt + 6 * tt ** 2))


def midpoint_shift(fac):
    """One instantaneous shift half-way (what a mode-seeking policy that knows start and goal
    but not the shift time would do)."""
    x0, goal, tt = _ends(fac)
    return np.where(tt < 0.5, x0, goal)


BASELINES = {"hold": hold, "jump": jump, "ramp": ramp, "min_jerk": min_jerk,
             "midpoint_shift": midpoint_shift}
# The rows every report prints beside the learned policies.
REPORTED = ("hold", "ramp", "min_jerk")
