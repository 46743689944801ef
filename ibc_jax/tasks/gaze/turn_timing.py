"""When the head shifts after a turn of talk starts (NumPy): the speaking cue's hold on *when*.

A turn start is a frame on which someone starts to speak who did not on the frame before
(`turn_starts`); a frame's lag is the time since the latest one. A shift's onset
(`shift_onsets`) is where one of `primitives.shift_extents`' shifts of the gaze, averaged over
0.2 s against an estimator's noise, begins. Per lag bin, the onsets over the exposure (the
counted frames at that lag, s) give a rate; its *lift* is that rate over the rate on every
counted frame (1: the turns say nothing about when the head moves; the simulator's facilitator,
which re-orients 0.2–0.8 s after 90 % of turn changes, has about 2 in the first half second):

* `turn_onsets(traj, stream)`: one whole session (`SessionStream`);
* `episode_turn_onsets(paths, lags, fps)`: 50-frame episodes, each frame's lag read from its
  session (the turns before the episode's first frame count), e.g. a policy's rollouts;
* `pooled_turn_onsets`: several of either, onsets and exposures summed;
* `session_history`: per frame, the seconds since the head last moved and since the latest
  turn start (what an episode's observation, starting on its first frame, does not hold).
"""

from __future__ import annotations

import numpy as np

from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.primitives import shift_extents
from ibc_jax.tasks.gaze.session import SessionStream


def turn_starts(speaking: np.ndarray) -> np.ndarray:
    """`[N]` the frames on which someone (any slot of `speaking [T, S]`) starts to speak who
    did not on the frame before: the turn starts (overlapping speech counts each new voice)."""
    spk = np.asarray(speaking) > 0
    return np.flatnonzero(np.concatenate([spk[:1].any(-1), (spk[1:] & ~spk[:-1]).any(-1)]))


TURN_SHIFT_MIN_RAD = 0.1   # a shift from one person to another (neighbouring faces ≥ 0.26 rad
                           # apart at six seats); an estimator's noise blip is far smaller
TURN_SMOOTH_S = 0.2        # head-pose noise of 0.01 rad per frame at 25 fps alone crosses the
                           # I-VT threshold (median speed 0.45 rad/s); a 0.2 s mean removes it


def moving_average(traj: np.ndarray, valid: np.ndarray, width: int):
    """`(smoothed [T, 2], valid [T])`: the centred mean of `traj [T, 2]` over `width` (odd)
    frames, shorter at the ends; a frame is valid when every frame of its window is."""
    x = np.asarray(traj, float)
    ok = np.asarray(valid, bool)
    h = width // 2
    c = np.concatenate([np.zeros((1, 2)), np.cumsum(np.where(ok[:, None], x, 0.0), 0)])
    bad = np.concatenate([[0], np.cumsum(~ok)])
    t = np.arange(len(x))
    lo, hi = np.maximum(t - h, 0), np.minimum(t + h + 1, len(x))
    out = (c[hi] - c[lo]) / (hi - lo)[:, None]
    return out, (bad[hi] - bad[lo]) == 0


def shift_onsets(traj: np.ndarray, fps: float, valid=None, smooth_s: float = TURN_SMOOTH_S,
                 min_amplitude: float = TURN_SHIFT_MIN_RAD) -> np.ndarray:
    """`[N]` the frames on which the shifts of `traj [T, 2]` begin: the shifts
    (`primitives.shift_extents`: I-VT runs with their slow start and end) of the trajectory
    averaged over `smooth_s` (`moving_average`; 0: as it is) that move at least
    `min_amplitude` rad from onset to end. The mean moves an onset up to `smooth_s / 2`
    earlier."""
    ok = np.ones(len(traj), bool) if valid is None else np.asarray(valid, bool)
    width = 2 * int(round(smooth_s * fps / 2)) + 1
    x, ok = moving_average(traj, ok, width) if width > 1 else (np.asarray(traj, float), ok)
    on, off = shift_extents(x, fps, ok)
    return on[np.linalg.norm(x[off] - x[on], axis=-1) >= min_amplitude]


def lag_frames(speaking: np.ndarray) -> np.ndarray:
    """`[T]` int: frames since the latest turn start of `speaking [T, S]` (`turn_starts`) at or
    before each frame; −1 before the first."""
    starts = turn_starts(speaking)
    t = np.arange(len(speaking))
    idx = np.searchsorted(starts, t, side="right") - 1
    return np.where(idx >= 0, t - starts[np.maximum(idx, 0)], -1)


def seconds_since(events: np.ndarray, fps: float, clip_s: float) -> np.ndarray:
    """`[T]` s since the latest frame of `events [T]` (bool) at or before each frame, the
    session's start counting as one, clipped at `clip_s`."""
    t = np.arange(len(events))
    last = np.maximum.accumulate(np.where(events, t, 0))
    return np.minimum((t - last) / fps, clip_s)


def session_history(stream: SessionStream, clip_s: float) -> dict:
    """`{"shift": [T], "turn": [T]}` s, per frame of a session: since the facilitator's head
    last moved faster than `metrics.SHIFT_SPEED` (what the live facilitator's `since_shift`
    tracks) and since the latest turn start, each clipped at `clip_s`."""
    fast = np.zeros(stream.num_frames, bool)
    fast[1:] = (np.linalg.norm(np.diff(stream.fac, axis=0), axis=-1) * stream.fps
                > metrics.SHIFT_SPEED)
    turns = np.zeros(stream.num_frames, bool)
    turns[turn_starts(stream.speaking)] = True
    return {"shift": seconds_since(fast, stream.fps, clip_s),
            "turn": seconds_since(turns, stream.fps, clip_s)}


def turn_onsets(traj: np.ndarray, stream: SessionStream, valid=None, max_lag_s: float = 3.0,
                bin_s: float = 0.25, smooth_s: float = TURN_SMOOTH_S,
                min_amplitude: float = TURN_SHIFT_MIN_RAD) -> dict:
    """When the shifts of `traj [T, 2]` (`shift_onsets`) begin after the turns of `stream`
    start: per lag bin `[i · bin_s, (i + 1) · bin_s)` s after the latest turn start (up to
    `max_lag_s`), the shift onsets and the exposure (usable frames at that lag, s); frames
    before the first turn start or unusable under `valid [T]` do not count.

    Returns `edges_s [B + 1]`, `onsets [B]` int, `exposure_s [B]`, `rate_per_s [B]` (onsets /
    exposure), `lift [B]` (the rate / the rate over every counted frame, lags past `max_lag_s`
    included), `onsets_total`, `exposure_total_s`, `rate_total_per_s`. Pooled over sessions by
    summing `onsets` and `exposure_s` (`pooled_turn_onsets`)."""
    if len(traj) != stream.num_frames:
        raise ValueError(f"turn_onsets: the trajectory has {len(traj)} frames, session "
                         f"{stream.name!r} {stream.num_frames}")
    ok = np.ones(len(traj), bool) if valid is None else np.asarray(valid, bool)
    lags = np.where(ok, lag_frames(stream.speaking), -1)
    on = shift_onsets(traj, stream.fps, ok, smooth_s, min_amplitude)
    return _binned(lags[on], lags, stream.fps, max_lag_s, bin_s)


def episode_turn_onsets(paths: np.ndarray, lags: np.ndarray, fps: float,
                        max_lag_s: float = 3.0, bin_s: float = 0.25,
                        smooth_s: float = TURN_SMOOTH_S,
                        min_amplitude: float = TURN_SHIFT_MIN_RAD) -> dict:
    """`turn_onsets` of episodes `paths [E, K, 2]` whose frames lie `lags [E, K]` frames after
    their session's latest turn start (−1: none yet, not counted). An onset on an episode's
    first frame is a shift already under way and is not counted."""
    if np.shape(lags) != np.shape(paths)[:2]:
        raise ValueError(f"episode_turn_onsets: lags {np.shape(lags)} must be the paths' "
                         f"[episodes, frames] {np.shape(paths)[:2]}")
    on_lags = []
    for x, lag in zip(np.asarray(paths, float), np.asarray(lags), strict=True):
        on = shift_onsets(x, fps, None, smooth_s, min_amplitude)
        on_lags.append(lag[on[on > 0]])
    return _binned(np.concatenate(on_lags) if on_lags else np.zeros(0, int), np.ravel(lags),
                   fps, max_lag_s, bin_s)


def _binned(onset_lags: np.ndarray, frame_lags: np.ndarray, fps: float, max_lag_s: float,
            bin_s: float) -> dict:
    """The `turn_onsets` dict from the lags (frames; −1 = not counted) of the onsets and of
    every frame."""
    nbins = int(round(max_lag_s / bin_s))
    edges = np.arange(nbins + 1) * bin_s

    def which(lag):
        lag = np.asarray(lag)
        return np.where(lag >= 0, np.floor(lag / fps / bin_s + 1e-9), -1).astype(int)

    w_on, w_all = which(onset_lags), which(frame_lags)
    counted_on = w_on >= 0
    onsets = np.bincount(w_on[counted_on & (w_on < nbins)], minlength=nbins)
    exposure = np.bincount(w_all[(w_all >= 0) & (w_all < nbins)], minlength=nbins) / fps
    return _onset_rates(edges, onsets, exposure, int(counted_on.sum()),
                        float(np.sum(w_all >= 0)) / fps)


def _onset_rates(edges, onsets, exposure, total, total_s) -> dict:
    rate = np.divide(onsets, exposure, out=np.full(len(onsets), np.nan), where=exposure > 0)
    overall = total / total_s if total_s > 0 else float("nan")
    return {"edges_s": np.asarray(edges, float), "onsets": np.asarray(onsets, int),
            "exposure_s": np.asarray(exposure, float), "rate_per_s": rate,
            "lift": rate / overall if overall > 0 else np.full(len(onsets), np.nan),
            "onsets_total": int(total), "exposure_total_s": float(total_s),
            "rate_total_per_s": float(overall)}


def pooled_turn_onsets(parts: list[dict]) -> dict:
    """`turn_onsets` of several sessions (the same bins) pooled: onsets and exposures summed."""
    if not parts:
        raise ValueError("pooled_turn_onsets needs at least one session's turn_onsets")
    edges = parts[0]["edges_s"]
    if any(not np.array_equal(p["edges_s"], edges) for p in parts):
        raise ValueError("pooled_turn_onsets: the sessions' lag bins differ")
    return _onset_rates(edges, sum(p["onsets"] for p in parts),
                        sum(p["exposure_s"] for p in parts),
                        sum(p["onsets_total"] for p in parts),
                        sum(p["exposure_total_s"] for p in parts))
