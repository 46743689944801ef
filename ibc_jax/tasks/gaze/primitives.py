"""Gaze shifts as motion primitives: a minimum-jerk movement from where the head is to where it
lands, over a duration that grows with the amplitude, as people's head shifts do.

    x(t) = x0 + (x1 − x0) · m((t − onset) / T),   m(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1]

(Flash & Hogan 1985; peak speed 1.875 · A / T). A shift already under way carries its velocity
v0 (rad per frame) in: x(t) = x0 + (x1 − x0) · m(τ) + v0 · T · c(τ), c(τ) = τ − 6τ³ + 8τ⁴ − 3τ⁵,
the minimum-jerk movement that starts at (x0, v0, zero acceleration) and ends at rest on x1
(`continuation`; it never turns back while v0 · T ≤ 2.5 (x1 − x0) along the movement). A shift
still under way when an episode ends passes its last point x_e at phase τ_e: it is the shift to
x0 + (x_e − x0) / m(τ_e) (`in_flight_landing`). `ShiftTiming` is T = t0 + k · A (s, A in rad),
fitted to a recording's own shifts by `fit_shift_timing`; the simulator renders T = 0.25 s +
0.22 s/rad · A (0.33 s for 20°, 0.60 s for 90°). Every function takes numpy or jax arrays
(`xp`) and broadcasts over leading axes; positions are (yaw, pitch) in rad, times in frames
unless named `_s`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ibc_jax.tasks.gaze import metrics


def min_jerk(tau, xp=np):
    """The normalised minimum-jerk position profile m(τ), τ clipped to [0, 1]."""
    tau = xp.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)


def continuation(tau, xp=np):
    """c(τ) = τ − 6τ³ + 8τ⁴ − 3τ⁵, τ clipped to [0, 1]: c(0) = c(1) = 0, c'(0) = 1, c'(1) =
    c''(0) = c''(1) = 0 — the part of a minimum-jerk movement that a start velocity adds."""
    tau = xp.clip(tau, 0.0, 1.0)
    return tau * (1.0 + tau ** 2 * (-6.0 + tau * (8.0 - 3.0 * tau)))


@dataclasses.dataclass(frozen=True)
class ShiftTiming:
    """Shift duration T = `t0_s` + `k_s_per_rad` · amplitude (s), at least one frame."""

    t0_s: float = 0.25
    k_s_per_rad: float = 0.22

    def frames(self, amplitude, fps: float, xp=np):
        """Duration in frames (≥ 1) of shifts of `amplitude` rad at `fps`."""
        return xp.maximum((self.t0_s + self.k_s_per_rad * amplitude) * fps, 1.0)


def shift_position(start, target, onset, duration, k, xp=np, start_velocity=None):
    """Position `[..., 2]` at frame `k` of a shift from `start [..., 2]` to `target [..., 2]`
    that begins at frame `onset` and lasts `duration` frames (`start` before it, `target`
    after it); `start_velocity [..., 2]` (rad per frame): the velocity it starts with (a shift
    under way, module doc; None: from rest)."""
    tau = (xp.asarray(k, dtype=float) - onset) / duration
    x = start + (target - start) * min_jerk(tau, xp)[..., None]
    if start_velocity is None:
        return x
    return x + start_velocity * (duration * continuation(tau, xp))[..., None]


def in_flight_landing(start, passing, phase, xp=np):
    """`[..., 2]` where a minimum-jerk shift from `start` lands when it passes `passing` (both
    `[..., 2]` rad) at `phase` τ ∈ (0, 1] of its duration: start + (passing − start) / m(τ)."""
    return start + (passing - start) / min_jerk(phase, xp)[..., None]


def continuation_frames(start, target, start_velocity, frames, xp=np):
    """`[...]` the duration (frames, whole, 1 … `frames`) of a shift from `start` to `target`
    (`[..., 2]` rad) that starts with `start_velocity [..., 2]` (rad per frame): the remaining
    time of a minimum-jerk shift at its peak speed, 1.875 · R / v∥ (R the distance, v∥ the
    velocity along the movement), at most `frames` (the shift's own duration from rest);
    `frames` where the velocity does not point at the target."""
    d = target - start
    dist = xp.linalg.norm(d, axis=-1)
    along = xp.sum(start_velocity * d, axis=-1) / xp.maximum(dist, 1e-9)
    peak = xp.ceil(1.875 * dist / xp.maximum(along, 1e-9))
    return xp.where(along > 0, xp.clip(peak, 1.0, frames), frames)


def shift_extents(traj: np.ndarray, fps: float, valid: np.ndarray | None = None,
                  threshold: float = metrics.SHIFT_SPEED):
    """`(onsets, ends)` frame indices of the shifts of `traj [K, 2]`: the runs of
    `metrics.shift_runs` extended to where the speed falls below a quarter of the threshold
    (a shift's slow start and end belong to it)."""
    x = np.asarray(traj, float)
    speed = np.linalg.norm(np.diff(x, axis=0), axis=-1) * fps
    starts, ends, moving, ok = metrics.shift_runs(x, fps, valid, threshold)
    on, off = [], []
    for a, b in zip(starts[moving], ends[moving], strict=True):
        while a > 0 and ok[a - 1] and speed[a - 1] > threshold / 4:
            a -= 1
        while b < len(speed) and ok[b] and speed[b] > threshold / 4:
            b += 1
        on.append(a)
        off.append(b)
    return np.asarray(on, int), np.asarray(off, int)


def fit_shift_timing(trajectories, fps: float, min_amplitude: float = 0.1) -> ShiftTiming:
    """Least-squares T = t0 + k · A over the shifts (amplitude ≥ `min_amplitude` rad, not
    touching a trajectory's ends) of `trajectories` (`[E, K, 2]`, or a list of `[K_i, 2]`);
    the simulator's timing if fewer than 10 such shifts."""
    amp, dur = [], []
    for x in trajectories:
        x = np.asarray(x, float)
        for a, b in zip(*shift_extents(x, fps), strict=True):
            if a > 0 and b < len(x) - 1:
                size = float(np.linalg.norm(x[b] - x[a]))
                if size >= min_amplitude:
                    amp.append(size)
                    dur.append((b - a) / fps)
    if len(amp) < 10:
        return ShiftTiming()
    k, t0 = np.polyfit(np.asarray(amp), np.asarray(dur), 1)
    return ShiftTiming(t0_s=float(max(t0, 1.0 / fps)), k_s_per_rad=float(max(k, 0.0)))
