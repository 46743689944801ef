"""Evaluation metrics of the gaze task (NumPy; applied to rolled-out trajectories).

* `asm`: average success metric — an episode succeeds when the Euclidean distance between its
  final gaze and the target is <= 0.02 rad.
* `asm_reached`: the same threshold on the *closest* approach over the episode — the original
  particle env's `min_dist_to_first_goal < goal_distance` and the paper's "training and
  inference conclude after reaching the first goal" (shared/seed/paper.tex §Environment).
* `r2`: coefficient of determination of the predicted trajectory against the ground truth, per
  axis, pooled over all frames of all episodes, on the displacement from the episode's start
  (both start at the same recorded gaze, so the start itself explains nothing):
  R² = 1 − Σ(d̂ − d)² / Σ(d − mean d)², d = x − x[:, 0].
* `sparc`: spectral arc length (Balasubramanian et al. 2012/2015) of a speed profile, standard
  definition (zero-padding to 2^(ceil(log2 N) + 4), cut-off 10 Hz, amplitude threshold 0.05).
  A profile whose spectrum is zero (no movement) has no defined SPARC: we return NaN, and
  `sparc_axes` averages over the episodes where it is defined and reports how many were not.
  Values are on the standard scale (a single smooth reach ≈ −1.4); the paper's −30 … −435 are not.
"""

from __future__ import annotations

import numpy as np

SUCCESS_RAD = 0.02


def asm(final: np.ndarray, goal: np.ndarray, threshold: float = SUCCESS_RAD) -> float:
    """`final [E, 2]`, `goal [E, 2]` (rad) → fraction of episodes within `threshold`."""
    d = np.linalg.norm(np.asarray(final) - np.asarray(goal), axis=-1)
    return float(np.mean(d <= threshold))


def asm_reached(traj: np.ndarray, goal: np.ndarray, threshold: float = SUCCESS_RAD) -> float:
    """`traj [E, K, 2]`, `goal [E, 2]` (rad) → fraction of episodes that come within `threshold`
    of the goal at any frame."""
    d = np.linalg.norm(np.asarray(traj) - np.asarray(goal)[:, None], axis=-1)
    return float(np.mean(d.min(axis=1) <= threshold))


def r2(pred: np.ndarray, true: np.ndarray) -> float:
    """`pred`, `true` `[E, K]` one axis; pooled R² of displacements from `true[:, 0]`."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    d_true = true - true[:, :1]
    d_pred = pred - true[:, :1]
    ss_res = np.sum((d_pred - d_true) ** 2)
    ss_tot = np.sum((d_true - d_true.mean()) ** 2)
    return float(1.0 - ss_res / ss_tot) if ss_tot > 0 else float("nan")


def sparc(speed: np.ndarray, fs: float, padlevel: int = 4, fc: float = 10.0,
          amp_th: float = 0.05) -> float:
    """SPARC of one speed profile `speed [N] >= 0` sampled at `fs` Hz; NaN if it is all zero."""
    v = np.asarray(speed, float)
    nfft = int(2 ** (np.ceil(np.log2(len(v))) + padlevel))
    mag = np.abs(np.fft.fft(v, nfft))
    if mag.max() <= 0:
        return float("nan")
    mag = mag / mag.max()
    f = np.arange(nfft) * fs / nfft
    sel = f <= fc
    f, mag = f[sel], mag[sel]
    above = np.flatnonzero(mag >= amp_th)
    f, mag = f[above[0]:above[-1] + 1], mag[above[0]:above[-1] + 1]
    if len(f) < 2:
        return 0.0
    return float(-np.sum(np.sqrt((np.diff(f) / (f[-1] - f[0])) ** 2 + np.diff(mag) ** 2)))


def sparc_axes(traj: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray, int]:
    """`traj [E, K, 2]` (yaw, pitch) → per-episode SPARC of |d yaw/dt| and |d pitch/dt|
    (`[E]` each, NaN where undefined) and the number of undefined values."""
    speed = np.abs(np.diff(np.asarray(traj, float), axis=1)) * fs
    yaw = np.array([sparc(s, fs) for s in speed[..., 0]])
    pitch = np.array([sparc(s, fs) for s in speed[..., 1]])
    return yaw, pitch, int(np.isnan(yaw).sum() + np.isnan(pitch).sum())


def evaluate(pred: np.ndarray, true: np.ndarray, goal: np.ndarray, fs: float) -> dict:
    """All metrics for rolled-out `pred [E, K, 2]` vs recorded `true [E, K, 2]`, `goal [E, 2]`."""
    s_yaw, s_pitch, undefined = sparc_axes(pred, fs)
    t_yaw, t_pitch, _ = sparc_axes(true, fs)
    nanmean = lambda x: float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")
    return {
        "asm": asm(pred[:, -1], goal),
        "asm_reached": asm_reached(pred, goal),
        "final_distance": float(np.mean(np.linalg.norm(pred[:, -1] - goal, axis=-1))),
        "r2_pitch": r2(pred[..., 1], true[..., 1]),
        "r2_yaw": r2(pred[..., 0], true[..., 0]),
        "sparc_pitch": nanmean(s_pitch),
        "sparc_yaw": nanmean(s_yaw),
        "sparc_undefined": undefined,
        "sparc_pitch_human": nanmean(t_pitch),
        "sparc_yaw_human": nanmean(t_yaw),
        "num_episodes": int(len(pred)),
    }
