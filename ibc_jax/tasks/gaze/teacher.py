"""What the live facilitator learns from the human: its inputs and its labels, per frame of a
recorded session (`SessionStream`), computed with the human's own gaze as the head.

`teacher_features` runs the tick's own timers and `live.features` over the human's gaze (the
training inputs, `[T, 51]`, `live.LIVE_LAYOUT`); the labels are the human's fixations, cut at
the shifts `primitives.shift_extents` finds: `fixation_targets` (where the fixation
`lookahead_frames` ahead lands), `shift_starts` (the *when* model's per-tick shift starts) and
`training_targets` (the labels of `LiveConfig.target`). Angles are (yaw, pitch) in rad, times
in s unless named `_frames`; NumPy in, NumPy out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.episodes import SPEAKING_DIM
from ibc_jax.tasks.gaze.live import LiveConfig, LiveObs, features
from ibc_jax.tasks.gaze.primitives import shift_extents
from ibc_jax.tasks.gaze.session import SessionStream


def teacher_features(cfg: LiveConfig, stream: SessionStream) -> np.ndarray:
    """`[T, 51]`: the features of every frame with the human's own gaze as the head (the
    training inputs), computed by the same timers and `features` as the live ticks."""
    obs = LiveObs.from_stream(stream)
    fac = jnp.asarray(np.asarray(stream.fac, np.float32))

    @jax.jit
    def scan(fac, obs):
        first = jax.tree_util.tree_map(lambda x: x[0], obs)
        full = jnp.full((SPEAKING_DIM,), cfg.clip_s, jnp.float32)
        init = (full, jnp.float32(cfg.clip_s), jnp.float32(cfg.clip_s), first.speaking, fac[0])

        def body(carry, inputs):
            since_change, since_turn, since_shift, last, prev = carry
            o, pos = inputs
            changed = o.speaking != last
            dt = 1.0 / cfg.fps
            since_change = jnp.where(changed, 0.0, jnp.minimum(since_change + dt, cfg.clip_s))
            since_turn = jnp.where(changed.any(), 0.0, jnp.minimum(since_turn + dt, cfg.clip_s))
            fast = jnp.linalg.norm(pos - prev) * cfg.fps > metrics.SHIFT_SPEED
            since_shift = jnp.where(fast, 0.0, jnp.minimum(since_shift + dt, cfg.clip_s))
            feat = features(cfg, pos, since_shift, o, since_change, since_turn)
            return (since_change, since_turn, since_shift, o.speaking, pos), feat

        return jax.lax.scan(body, init, (obs, fac))[1]

    return np.asarray(scan(fac, obs))


def _fixations(stream: SessionStream):
    """`(on, off, medians [F, 2], which [T])`: the human's shift extents, the median gaze of
    each fixation between them (the first before the first shift), and each frame's fixation
    (a frame inside a shift: the one it lands in)."""
    fac = np.asarray(stream.fac, float)
    t_len = len(fac)
    on, off = shift_extents(fac, stream.fps, stream.fac_valid.astype(bool))
    bounds = np.concatenate([[0], off]).astype(int)
    ends = np.concatenate([on, [t_len]]).astype(int)
    medians = np.stack([np.median(fac[a:max(b, a + 1)], axis=0)
                        for a, b in zip(bounds, ends, strict=True)])
    which = np.minimum(np.searchsorted(ends, np.arange(t_len), side="right"),
                       len(medians) - 1)
    return on, off, medians, which


def fixation_targets(stream: SessionStream, lookahead_frames: int) -> np.ndarray:
    """`[T, 2]` labels of the `fixation_ahead` target: at frame t, where the human's fixation
    at frame t + `lookahead_frames` lands — the median gaze of that fixation, or, inside a
    shift, of the fixation it lands in (`primitives.shift_extents`)."""
    _, _, medians, which = _fixations(stream)
    t_len = len(which)
    ahead = np.minimum(np.arange(t_len) + lookahead_frames, t_len - 1)
    return medians[which[ahead]]


def _inside(on, off, t_len: int) -> np.ndarray:
    """`[T]` bool: the frames inside one of the shifts `[on, off)`."""
    inside = np.zeros(t_len, bool)
    for a, b in zip(on, off, strict=True):
        inside[a:b] = True
    return inside


def shift_starts(stream: SessionStream) -> tuple[np.ndarray, np.ndarray]:
    """`(labels [T, 1], usable [T])` of the *when* model of `target = "hazard"`: 1 on the
    last fixation frame before each of the human's shifts (a tick launched there moves the head
    on the shift's first frame), 0 on every other fixation frame; frames inside a shift (when
    the robot proposes nothing) and on unusable gaze are not usable. A model regressing it
    estimates the per-tick probability that a shift starts — the discrete-time hazard."""
    on, off, _, _ = _fixations(stream)
    t_len = stream.num_frames
    labels = np.zeros((t_len, 1), np.float32)
    labels[np.maximum(on - 1, 0), 0] = 1.0
    return labels, stream.fac_valid.astype(bool) & ~_inside(on, off, t_len)


def training_targets(cfg: LiveConfig, stream: SessionStream) -> tuple[np.ndarray, np.ndarray]:
    """`(labels [T, act_dim], usable [T])` of `cfg.target`. `next_fixation`: at a frame of
    fixation k, where fixation k + 1 lands and u of the seconds until the shift there starts
    (the human's `lookahead_frames` are not used); frames inside a shift (when the robot is
    committed and proposes nothing), after the last shift and on unusable gaze are not
    usable. `hazard` (its *where* model): where fixation k + 1 lands, on the last
    `cfg.where_frames` frames of fixation k before the shift (the *when* model's labels:
    `shift_starts`)."""
    usable = stream.fac_valid.astype(bool).copy()
    if cfg.target == "fixation_ahead":
        return fixation_targets(stream, cfg.lookahead_frames), usable
    on, off, medians, which = _fixations(stream)
    t_len = len(which)
    frame = np.arange(t_len)
    inside = _inside(on, off, t_len)
    nxt = np.minimum(which + 1, len(medians) - 1)
    if cfg.target == "hazard":
        before = np.zeros(t_len, bool)
        for a in on:
            before[max(a - cfg.where_frames, 0):a] = True
        return medians[nxt], usable & before & ~inside
    onset = np.concatenate([on, [t_len]])[np.minimum(which, len(on))]
    usable &= ~inside & (which < len(on))
    tau = np.maximum(onset - frame, 0) / stream.fps
    labels = np.concatenate([medians[nxt], cfg.encode_onset(np.minimum(tau, cfg.clip_s))
                             [:, None]], -1)
    return labels, usable
