"""Gaze shifts as the action: *when* the next shift starts and *where* it lands, learned; *how*
it moves, a minimum-jerk primitive (`primitives`).

The action of the `"shift"` design (`design.GazeDesign(action="shift")`) is an episode's plan of
at most two shifts, read from the frame at which the policy decides (frame k, 0 ≤ k ≤ 48):

* `shifts = 1`: `[Δ1]` — the onset of the shift to the goal, in frames relative to k
  (T1 − k, negative when it is overdue);
* `shifts = 2`: `[Δ1, L1 − goal (yaw, pitch), Δ2]` — the first shift's onset, where it lands
  relative to the goal (rad; ≈ 0 when the human makes one shift) and the onset of a second
  shift, to the goal (T2 − k).

Training targets (`targets`) come from the human's shifts in the recorded episode, segmented
once (`primitives.shift_extents`, the metrics' I-VT runs widened to their slow ends): T1 = the
first shift's onset frame, L1 = the gaze where it ends, T2 = the last shift's onset when there
are two or more. A shift that does not happen in the episode has the onset `NONE_ONSET` (60
frames: censored past the episode's last frame, 49). The targets are the same plan seen from
every frame k, so a pair never depends on where the human's head is at k: the policy that acts
on them (`ibc_jax.tasks.gaze.policy.shift_policy`) decides from what it can see (start, goal,
time, the others' gaze and speech), never from its own deviations.

`encode` / `decode` map between env units (frames, rad) and the agent's: onsets in episode
lengths (Δ / 49), landing offsets asinh-scaled (knee s rad), so "lands on the goal" keeps its
precision.
"""

from __future__ import annotations

import numpy as np

from ibc_jax.tasks.gaze import primitives

NONE_ONSET = 60.0   # frames: the onset of a shift that does not happen in a 50-frame episode
LAST_FRAME = 49     # the frame an episode's goal is checked on


def act_dim(shifts: int) -> int:
    """Action size of a plan of `shifts` (1 or 2) shifts: 1 or 4."""
    return 1 if shifts == 1 else 4


def plans(fac: np.ndarray, fps: float) -> np.ndarray:
    """`[E, 4]` the human's plan per episode, `(T1, L1 yaw, L1 pitch, T2)` (frames, rad): from
    the shifts of `fac [E, K, 2]` (`primitives.shift_extents`): T1 the first onset, L1 the gaze
    at its end, T2 the last onset when there are two or more; `NONE_ONSET` (and L1 = the goal)
    where a shift does not happen."""
    fac = np.asarray(fac, float)
    out = np.empty((len(fac), 4))
    for e, x in enumerate(fac):
        on, off = primitives.shift_extents(x, fps)
        last = len(x) - 1
        out[e, 0] = on[0] if len(on) else NONE_ONSET
        out[e, 1:3] = x[min(off[0], last)] if len(on) else x[-1]
        out[e, 3] = on[-1] if len(on) >= 2 else NONE_ONSET
    return out


def targets(fac: np.ndarray, fps: float, shifts: int) -> np.ndarray:
    """`[E, K − 1, act_dim]` env-unit actions at frames k = 0 … K − 2 (module doc): onsets
    relative to k (frames), the landing offset from the goal (rad)."""
    p = plans(fac, fps)
    k = np.arange(np.shape(fac)[1] - 1)[None, :]                  # [1, K - 1]
    d1 = p[:, :1] - k
    if shifts == 1:
        return d1[..., None]
    goal = np.asarray(fac, float)[:, -1]
    off = np.broadcast_to((p[:, 1:3] - goal)[:, None], d1.shape + (2,))
    return np.concatenate([d1[..., None], off, (p[:, 3:] - k)[..., None]], axis=-1)


def encode(a, knee: float, xp=np):
    """Env units `[..., A]` → the agent's: onsets / 49, offsets knee · asinh(offset / knee)."""
    a = xp.asarray(a)
    onsets = a[..., :1] / LAST_FRAME
    if a.shape[-1] == 1:
        return onsets
    off = knee * xp.arcsinh(a[..., 1:3] / knee)
    return xp.concatenate([onsets, off, a[..., 3:] / LAST_FRAME], axis=-1)


def decode(u, knee: float, xp=np):
    """Inverse of `encode`."""
    u = xp.asarray(u)
    onsets = u[..., :1] * LAST_FRAME
    if u.shape[-1] == 1:
        return onsets
    off = knee * xp.sinh(u[..., 1:3] / knee)
    return xp.concatenate([onsets, off, u[..., 3:] * LAST_FRAME], axis=-1)


def fixation_noise(fac: np.ndarray, fps: float, threshold: float = 0.25) -> np.ndarray:
    """`[2]` (rad): a robust estimate of the per-frame white-noise std of `fac [E, K, 2]` during
    fixations: 1.4826 · median |x[t+1] − 2x[t] + x[t−1]| / √6 over the frames t whose 4-frame
    mean speed ‖x[t+2] − x[t−2]‖ · fps / 4 is below `threshold` rad/s (a white series of std σ
    has second differences of std √6 σ; slow sway adds little, and the 4-frame speed selects
    fixations without selecting the noise)."""
    x = np.asarray(fac, float)
    slow = np.linalg.norm(x[:, 4:] - x[:, :-4], axis=-1) * fps / 4 < threshold   # t = 2..K-3
    d2 = (x[:, 3:-1] - 2 * x[:, 2:-2] + x[:, 1:-3])[slow]                          # [N, 2]
    return 1.4826 * np.median(np.abs(d2), axis=0) / np.sqrt(6.0)
