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
  `sparc_joined`: the same SPARC over all of a cell's speed profiles joined end to end (one long
  profile, as a whole-session computation would see them): the scale of the paper's figures.

Human-likeness (beyond the paper's metrics), from the one shift segmentation of the project
(`shift_runs`, I-VT: a frame-to-frame step is part of a *shift* when the gaze speed ‖ΔG‖·fps
exceeds `SHIFT_SPEED`, else of a *fixation*; maximal runs of each are the segments, truncated
by the episode's window, the same for policy and human) and the one looked-at rule
(`looked_at`). The simulator's validation (`data_prep.gaze.stats`) uses the same two.

* `dwell_times`: fixation durations (s, steps / fps); `shift_amplitudes`: ‖G_end − G_start‖
  of each shift (rad); compared between rollout and human by the 1-D Wasserstein distance
  `wasserstein1` (the area between the two empirical CDFs; NaN when either side has none).
* `speaker_gaze_fraction`: of the frames on which a participant speaks, the fraction on which
  the facilitator looks at a speaking participant — looking at seat j meaning the gaze is
  within `LOOK_TOLERANCE` rad of the direction of j's face (the nearest such seat).

Timing (what R² of a decisive shift hinges on):

* `crossing_frame`: the first frame on which a path has covered a fraction q of its episode's
  start → goal displacement (its projection on it); `timing_error`: the mean |frame error| of
  a policy's crossings against the human's, beside a constant crossing's (the human's median,
  a policy that knows nothing of *when*), on the episodes whose goal is at least
  `TIMING_MIN_AMPLITUDE` from the start.
"""

from __future__ import annotations

import numpy as np

SUCCESS_RAD = 0.02
# I-VT's classic saccade threshold, 30 °/s ≈ 0.5 rad/s (Salvucci & Goldberg 2000): head shifts
# of 20–90° peak at 1.875·A/T ≈ 1.7–4.7 rad/s (min-jerk over 0.3–0.6 s), sway and estimator
# noise stay far below it.
SHIFT_SPEED = 0.5      # rad/s
# Looking at a face = the gaze within 0.25 rad (14°) of its direction: above L2CS-Net's 10.4°
# mean error on Gaze360, below half of the 30° between neighbouring faces seen by a six-person
# circle's facilitator, so two faces' regions never overlap.
LOOK_TOLERANCE = 0.25  # rad
# Timing is scored where there is a shift to time: a goal 0.15 rad (8.6°) or more from the start.
TIMING_MIN_AMPLITUDE = 0.15  # rad


def asm(final: np.ndarray, goal: np.ndarray, threshold: float = SUCCESS_RAD) -> float:
    """`final [E, 2]`, `goal [E, 2]` (rad) → fraction of episodes within `threshold`."""
    d = np.linalg.norm(np.asarray(final) - np.asarray(goal), axis=-1)
    return float(np.mean(d <= threshold))


def asm_reached(traj: np.ndarray, goal: np.ndarray, threshold: float = SUCCESS_RAD) -> float:
    """`traj [E, K, 2]`, `goal [E, 2]` (rad) → fraction of episodes that come within `threshold`
    of the goal at any frame."""
    d = np.linalg.norm(np.asarray(traj) - np.asarray(goal)[:, None], axis=-1)
    return float(np.mean(d.min(axis=1) <= threshold))


def r2(pred: np.ndarray, true: np.ndarray, weights=None) -> float:
    """`pred`, `true` `[E, K]` one axis; pooled R² of displacements from `true[:, 0]`;
    `weights [K]`: per-frame weights (e.g. frames kept from a longer episode, each standing for
    those up to the next)."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    d_true = true - true[:, :1]
    d_pred = pred - true[:, :1]
    w = np.ones_like(d_true) if weights is None else np.broadcast_to(
        np.asarray(weights, float), d_true.shape)
    mean = np.sum(w * d_true) / np.sum(w)
    ss_res = np.sum(w * (d_pred - d_true) ** 2)
    ss_tot = np.sum(w * (d_true - mean) ** 2)
    return float(1.0 - ss_res / ss_tot) if ss_tot > 0 else float("nan")


def crossing_frame(traj: np.ndarray, goal: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """`traj [E, K, 2]`, `goal [E, 2]` (rad) → `[E]` int: the first frame k on which the
    projection of traj[k] − traj[0] on goal − traj[0] reaches `fraction` of ‖goal − traj[0]‖,
    K where it never does (or the goal is the start)."""
    traj, goal = np.asarray(traj, float), np.asarray(goal, float)
    d = goal - traj[:, 0]
    norm2 = np.sum(d ** 2, axis=-1)
    covered = np.einsum("ekc,ec->ek", traj - traj[:, :1], d) / np.where(norm2 > 0, norm2, 1)[:, None]
    hit = (covered >= fraction) & (norm2 > 0)[:, None]
    return np.where(hit.any(axis=1), hit.argmax(axis=1), traj.shape[1])


def timing_error(pred: np.ndarray, true: np.ndarray, goal: np.ndarray, fraction: float = 0.5,
                 min_amplitude: float = TIMING_MIN_AMPLITUDE) -> dict:
    """`pred`, `true [E, K, 2]`, `goal [E, 2]` (rad; `true[:, 0]` the start of both) → on the
    episodes with ‖goal − start‖ ≥ `min_amplitude`: `episodes`, `mae_frames` (mean |crossing of
    pred − crossing of true|), `constant_mae_frames` (the same for a crossing on the human's
    median frame), `bias_frames` (mean signed error, + = late) and `correlation` (of the two
    crossings; NaN when either is constant). NaNs when no episode qualifies."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    keep = np.linalg.norm(np.asarray(goal, float) - true[:, 0], axis=-1) >= min_amplitude
    if not keep.any():
        return dict(episodes=0, mae_frames=np.nan, constant_mae_frames=np.nan,
                    bias_frames=np.nan, correlation=np.nan)
    # The policy's crossing measured from the human's start: what R²'s displacements use.
    start = true[keep, :1]
    t = crossing_frame(true[keep], goal[keep], fraction)
    p = crossing_frame(np.concatenate([start, pred[keep, 1:]], axis=1), goal[keep], fraction)
    err = (p - t).astype(float)
    corr = (float(np.corrcoef(p, t)[0, 1]) if np.std(p) > 0 and np.std(t) > 0 else np.nan)
    return dict(episodes=int(keep.sum()), mae_frames=float(np.mean(np.abs(err))),
                constant_mae_frames=float(np.mean(np.abs(t - np.median(t)))),
                bias_frames=float(np.mean(err)), correlation=corr)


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


def sparc_joined(traj: np.ndarray, fs: float) -> tuple[float, float]:
    """`traj [E, K, 2]` → SPARC (yaw, pitch) of the per-axis speed profiles of all episodes
    joined end to end (`[E · (K − 1)]` samples): the whole-recording reading of SPARC."""
    speed = np.abs(np.diff(np.asarray(traj, float), axis=1)) * fs
    return sparc(speed[..., 0].reshape(-1), fs), sparc(speed[..., 1].reshape(-1), fs)


def shift_runs(traj: np.ndarray, fs: float, valid: np.ndarray | None = None,
               threshold: float = SHIFT_SPEED):
    """The one shift segmentation (I-VT) of a trajectory `traj [K, 2]` (rad) at `fs` Hz.

    Step t (frame t → t + 1) is *moving* when its speed ‖G[t+1] − G[t]‖·fs exceeds `threshold`
    (rad/s). Returns `(starts, ends, moving, usable)`: the maximal runs of equal `moving` over
    the K − 1 steps, as step indices [start, end) with their kind, and `usable [K − 1]` (both
    frames of the step valid; `valid [K]` bool, None = all). A step touching an invalid frame
    is never moving, so such a run is a fixation; measures that need clean runs check
    `usable` over the run (e.g. `data_prep.gaze.stats`)."""
    x = np.asarray(traj, float)
    speed = np.linalg.norm(np.diff(x, axis=0), axis=-1) * fs                   # [K - 1]
    usable = (np.ones(len(speed), bool) if valid is None
              else np.asarray(valid, bool)[1:] & np.asarray(valid, bool)[:-1])
    moving = np.where(usable, np.nan_to_num(speed) > threshold, False)
    edges = np.flatnonzero(np.diff(moving.astype(int))) + 1
    starts = np.concatenate([[0], edges]).astype(int)
    ends = np.concatenate([edges, [len(moving)]]).astype(int)
    return starts, ends, moving[starts], usable


def segment(traj: np.ndarray, fs: float, threshold: float = SHIFT_SPEED):
    """`(dwell [F] s, amplitudes [S] rad)` of one trajectory `[K, 2]` (`shift_runs`): the
    durations of the fixations (steps / fs) and the amplitudes ‖G[end] − G[start]‖ of the
    shifts."""
    x = np.asarray(traj, float)
    starts, ends, kind, _ = shift_runs(x, fs, threshold=threshold)
    dwell = (ends - starts)[~kind] / fs
    amp = np.linalg.norm(x[ends[kind]] - x[starts[kind]], axis=-1)
    return dwell, amp


def segments(traj: np.ndarray, fs: float, threshold: float = SHIFT_SPEED):
    """`traj [E, K, 2]` → `(dwell times [F] s, shift amplitudes [S] rad, shifts per episode)`
    pooled over the episodes."""
    parts = [segment(t, fs, threshold) for t in np.asarray(traj)]
    dwell = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0)
    amp = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0)
    return dwell, amp, len(amp) / max(len(parts), 1)


def wasserstein1(a: np.ndarray, b: np.ndarray) -> float:
    """1-D Wasserstein-1 distance between the empirical distributions of samples `a`, `b`:
    ∫ |F_a(x) − F_b(x)| dx (units of the samples); NaN if either is empty."""
    a, b = np.sort(np.asarray(a, float)), np.sort(np.asarray(b, float))
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    grid = np.concatenate([a, b])
    grid.sort()
    fa = np.searchsorted(a, grid[:-1], side="right") / len(a)
    fb = np.searchsorted(b, grid[:-1], side="right") / len(b)
    return float(np.sum(np.abs(fa - fb) * np.diff(grid)))


def looked_at(gaze: np.ndarray, targets: np.ndarray, present: np.ndarray,
              tolerance: float = LOOK_TOLERANCE) -> np.ndarray:
    """The one looked-at rule: `[...]` index of the target looked at (−1: none) — the nearest of
    `targets [..., P, 2]` (the (yaw, pitch) at which the gaze would meet each target, rad;
    `present [..., P]` true where the target is there) within `tolerance` rad (Euclidean in
    (yaw, pitch)) of `gaze [..., 2]` (NaN: none). Leading axes broadcast, e.g. a rollout
    `[E, K, 2]` against per-frame faces `[E, K, P, 2]`, or every person of a table `[T, P, 2]`
    against everyone's face `[T, P, P, 2]`."""
    d = np.linalg.norm(np.asarray(gaze, float)[..., None, :] - np.asarray(targets, float),
                       axis=-1)
    d = np.where(np.asarray(present, bool) & np.isfinite(d), d, np.inf)
    nearest = np.argmin(d, axis=-1)
    return np.where(np.min(d, axis=-1) <= tolerance, nearest, -1)


def speaker_gaze_fraction(traj: np.ndarray, faces: np.ndarray, mask: np.ndarray,
                          speaking: np.ndarray, tolerance: float = LOOK_TOLERANCE) -> float:
    """Of the frames on which a participant speaks (`speaking [E, K, P]` 0/1, participants in
    the order of `faces [E, K, P, 2]`, the per-frame directions of their faces; `mask [E, P]`
    or `[E, K, P]` 1 = present), the fraction on which the gaze `traj [E, K, 2]` looks at a
    speaking one; NaN without such frames."""
    mask = np.asarray(mask)
    present = mask[:, None] if mask.ndim == 2 else mask
    who = looked_at(traj, faces, np.broadcast_to(present, np.shape(faces)[:-1]) > 0, tolerance)
    spk = np.asarray(speaking) > 0
    listening = spk.any(-1)
    if not listening.any():
        return float("nan")
    hit = np.take_along_axis(spk, np.clip(who, 0, None)[..., None], axis=-1)[..., 0] & (who >= 0)
    return float(hit[listening].mean())


def human_likeness(pred: np.ndarray, true: np.ndarray, fs: float, faces=None, mask=None,
                   speaking=None) -> dict:
    """Dwell-time and shift-amplitude distributions of the rollout `pred [E, K, 2]` against the
    human's `true [E, K, 2]` (Wasserstein-1, medians, shifts per episode) and, given the faces'
    per-frame directions `faces [E, K, P, 2]`, `mask` and participants' speech `speaking
    [E, K, P]` (`speaker_gaze_fraction`), how often each looks at the current speaker."""
    dp, ap, rate_p = segments(pred, fs)
    dt, at, rate_t = segments(true, fs)
    med = lambda x: float(np.median(x)) if len(x) else float("nan")
    out = {
        "dwell_w1_s": wasserstein1(dp, dt),
        "shift_amp_w1_rad": wasserstein1(ap, at),
        "dwell_median_s": med(dp), "dwell_median_s_human": med(dt),
        "shift_amp_median_rad": med(ap), "shift_amp_median_rad_human": med(at),
        "shifts_per_episode": rate_p, "shifts_per_episode_human": rate_t,
    }
    if faces is not None and speaking is not None:
        out["speaker_gaze"] = speaker_gaze_fraction(pred, faces, mask, speaking)
        out["speaker_gaze_human"] = speaker_gaze_fraction(true, faces, mask, speaking)
    return out


def evaluate(pred: np.ndarray, true: np.ndarray, goal: np.ndarray, fs: float) -> dict:
    """All metrics for rolled-out `pred [E, K, 2]` vs recorded `true [E, K, 2]`, `goal [E, 2]`."""
    s_yaw, s_pitch, undefined = sparc_axes(pred, fs)
    t_yaw, t_pitch, _ = sparc_axes(true, fs)
    j_yaw, j_pitch = sparc_joined(pred, fs)
    h_yaw, h_pitch = sparc_joined(true, fs)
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
        "sparc_joined_pitch": j_pitch, "sparc_joined_yaw": j_yaw,
        "sparc_joined_pitch_human": h_pitch, "sparc_joined_yaw_human": h_yaw,
        "num_episodes": int(len(pred)),
    }
