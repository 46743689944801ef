"""The simulator's posterior of the facilitator's head (docs/gaze_study.md §D8): E[x_k | what
is known] under `data_prep.gaze.simulator`'s own model, by Monte Carlo over what it has not yet
drawn, with the targets' Gaussian jitter integrated out exactly.

* `posterior` (privileged, Σ): every turn of the session, the future's too, the head's sway and
  the facilitator's hidden state at the episode's start (its dwell clock's age, its segments
  and their exact targets) — more than any policy sees;
* `causal_posterior` (Π_k): the turns up to frame k only (the later ones drawn), the
  facilitator drawn afresh from `BURN_IN_S` before frame 0 on them, and a shift under way on
  frame 0 given (frames −1 and 0 all but give it) — a little more than an episode's
  observation, so still an upper bound on what a policy can know.

Both condition on the recorded gaze on frames −1, 0 and 49 (the goal) with the estimator's noise
N(0, `noise_std`²). Drawn per sample: the clock's next ticks (log-normal, the first given the
clock's age where it is known), which turn changes make the facilitator re-orient and when, the
merge of segments closer than `min_segment_s`, each new segment's target (the style's
probabilities given the speaker; half of them drawn at the target nearest the recorded gaze,
importance-weighted back). The one approximation: a new shift's duration is taken from its
target's centre, not its jittered point (≤ 0.22 s/rad · 0.1 rad ≈ 0.7 frames for "away").
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.special import ndtr, ndtri

from data_prep.gaze import simulator
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH

NATURAL_TICKS = 8      # future dwell-clock ticks drawn per sample (≥ 3 s at any style's median)
TURNS = 8              # turn changes considered per episode, from 0.8 s before its start
NEW_SEGMENTS = 6       # new segments kept per sample (their starts beyond these are unused)
AWAY_SD = (0.1, 0.05)  # (yaw, pitch) spread of the facilitator's "away" target (`_targets`)
NEVER = 1e9            # s: the start of a segment that does not come
PLAUSIBLE = 1e-3       # a sample whose weight is at least this × the largest is a possible path


@dataclasses.dataclass(frozen=True)
class Session:
    """One simulated session's hidden draws (`simulator.FacilitatorDraws`) with what every
    episode's prior needs: `cfg`, `clean [T, 2]` its noiseless head, `candidates [C]` every
    candidate segment start before merging (s, sorted), `first_reorient_s` when the first
    re-orientation (the one the simulator drops) falls."""

    cfg: simulator.SimConfig
    draws: simulator.FacilitatorDraws
    clean: np.ndarray
    candidates: np.ndarray
    first_reorient_s: float

    @classmethod
    def replay(cls, cfg: simulator.SimConfig, seed: int) -> Session:
        d = simulator.replay_facilitator(cfg, seed)
        ev = d.events
        reorient = ev.reorient_at[ev.reorients]
        clean = simulator.render(d.segments, d.targets, cfg.fps, cfg.num_frames,
                                 cfg.shift_t0_s, cfg.shift_k_s_per_rad)
        cand = np.sort(np.concatenate([[0.0], ev.natural, reorient[1:]]))
        return cls(cfg, d, clean, cand, float(reorient[0]) if len(reorient) else np.inf)


def _lognormal_above(rng, median, sigma, lower, shape):
    """Log-normal draws `shape` (s) conditioned on exceeding `lower [shape[:-1] or broadcast]`."""
    z_lo = (np.log(np.maximum(lower, 1e-9)) - np.log(median)) / sigma
    tail = ndtr(-z_lo)                          # P(z > z_lo), kept small without cancelling
    u = rng.uniform(0.0, 1.0, shape) * tail
    return median * np.exp(-sigma * ndtri(np.maximum(u, 1e-300)))


def _future_starts(ses: Session, t0_s, rng, m):
    """`[B, M, NEW_SEGMENTS]` the segment starts after `t0_s [B]` (s; `NEVER` past the last), drawn
    given everything the session drew up to `t0_s`."""
    cfg, d = ses.cfg, ses.draws
    style = simulator.STYLES[cfg.facilitator_type]
    b = len(t0_s)
    # The dwell clock: its last tick, then a tick after at least its age, then fresh dwells.
    nat = d.events.natural
    i = np.searchsorted(nat, t0_s, side="right") - 1
    last_tick = np.where(i >= 0, nat[np.maximum(i, 0)], 0.0)
    first = last_tick[:, None] + _lognormal_above(
        rng, style.dwell_median_s, cfg.dwell_sigma, (t0_s - last_tick)[:, None], (b, m))
    more = style.dwell_median_s * np.exp(cfg.dwell_sigma *
                                         rng.standard_normal((b, m, NATURAL_TICKS - 1)))
    ticks = first[..., None] + np.concatenate([np.zeros((b, m, 1)), np.cumsum(more, -1)], -1)
    # Re-orientations after turn changes not yet resolved at t0: pending ones, future ones.
    lo_lat, hi_lat = cfg.reorient_latency_s
    ts = d.turn_starts
    j = np.searchsorted(ts, t0_s - hi_lat, side="right")[:, None] + np.arange(TURNS)  # [B, J]
    exists = j < len(ts)
    j = np.minimum(j, len(ts) - 1)
    happened = d.events.reorients[j] & (d.events.reorient_at[j] <= t0_s[:, None])
    elapsed = t0_s[:, None] - ts[j]
    lat_from = np.clip(elapsed, lo_lat, hi_lat)
    late = (hi_lat - lat_from) / (hi_lat - lo_lat)        # P(latency > elapsed)
    p = cfg.reorient_prob
    pending = np.where(exists & ~happened, p * late / np.maximum(1 - p + p * late, 1e-12), 0.0)
    on = rng.random((b, m, TURNS)) < pending[:, None]
    # The simulator drops the first re-orientation of the session: one still to come.
    drop = (ses.first_reorient_s > t0_s)[:, None, None] & on & (np.cumsum(on, -1) == 1)
    at = ts[j][:, None] + lat_from[:, None] + rng.random((b, m, TURNS)) * (
        hi_lat - lat_from)[:, None]
    reorient = np.where(on & ~drop, at, NEVER)
    # Merge: a candidate within min_segment_s of the one before it (the last past one
    # included) is no segment start.
    k = np.searchsorted(ses.candidates, t0_s, side="right") - 1
    last_cand = np.broadcast_to(ses.candidates[k][:, None, None], (b, m, 1))
    cand = np.sort(np.concatenate([last_cand, ticks, reorient], -1), -1)
    kept = np.where(np.diff(cand, axis=-1) >= cfg.min_segment_s, cand[..., 1:], NEVER)
    return np.sort(kept, -1)[..., :NEW_SEGMENTS]


def _target_prior(ses: Session, speaker):
    """`[..., P + 1]` the facilitator's target probabilities (seats, then away) for segments
    begun while `speaker [...]` holds the floor (`simulator._targets`)."""
    cfg = ses.cfg
    style = simulator.STYLES[cfg.facilitator_type]
    p = cfg.num_people
    seat = np.arange(p)
    listen = (speaker != 0)[..., None]
    spk = speaker[..., None]
    w_listen = np.where(seat == spk, style.look_speaker_listening,
                        np.where((seat != 0) & (seat != spk),
                                 cfg.look_other_listening / max(p - 2, 1), 0.0))
    away_listen = np.clip(1 - style.look_speaker_listening - cfg.look_other_listening, 0, 1)
    w_speak = np.where(seat != 0, style.look_listener_speaking / (p - 1), 0.0)
    w = np.where(listen, w_listen, w_speak)
    away = np.where(listen[..., 0], away_listen, 1 - style.look_listener_speaking)
    w = np.concatenate([w, away[..., None]], -1)
    return w / w.sum(-1, keepdims=True)


def _summary(log_w, cond, cond_var, rng):
    """From the samples' log weights `[B, M]` and their paths' conditional means and variances
    `[B, M, F, 2]`: `(weights [B, M], posterior mean [B, F, 2], variance [B, F, 2], the most
    typical sample [B], a sample drawn by weight [B])`. The most typical is the plausible one
    (weight ≥ `PLAUSIBLE` × the largest) nearest the mean: a fixed path's expected squared
    error is its distance to the mean plus the posterior's variance."""
    w = np.exp(log_w - log_w.max(1, keepdims=True))
    w /= w.sum(1, keepdims=True)
    mean = np.einsum("bm,bmfa->bfa", w, cond)
    var = np.einsum("bm,bmfa->bfa", w, (cond - mean[:, None]) ** 2 + cond_var)
    far = np.sum((cond - mean[:, None]) ** 2, (2, 3))
    typical = np.argmin(np.where(w >= PLAUSIBLE * w.max(1, keepdims=True), far, np.inf), 1)
    drawn = (rng.random((len(w), 1)) > np.cumsum(w, 1)).sum(1).clip(0, w.shape[1] - 1)
    return w, mean, var, typical, drawn


@dataclasses.dataclass(frozen=True)
class Posterior:
    """Of the head on frames 0..49 of `B` episodes, all `[B, 50, 2]` (rad) but `ess [B]`: the
    posterior `mean` and per-frame `var` (rad²), the most `typical` human path (the plausible
    sample nearest the mean), one path `drawn` from the posterior, the samples' effective
    number `ess`."""

    mean: np.ndarray
    var: np.ndarray
    typical: np.ndarray
    drawn: np.ndarray
    ess: np.ndarray
    usable: np.ndarray | None = None


def posterior(ses: Session, start_frames, obs_prev, obs0, goal, rng, m):
    """The posterior of the facilitator's head on episodes starting at `start_frames [B]` of
    `ses`, given Σ (module doc) and the recorded gaze `obs_prev`, `obs0`, `goal` `[B, 2]` (rad)
    on frames −1, 0, 49; `m` samples each.

    Returns a `Posterior` of the noiseless head (rad, sway not added)."""
    cfg, d = ses.cfg, ses.draws
    style = simulator.STYLES[cfg.facilitator_type]
    fps, sd_noise = cfg.fps, cfg.noise_std
    b = len(start_frames)
    t0_s = start_frames / fps
    tw = (start_frames[:, None] + np.arange(-1, EPISODE_LENGTH)) / fps       # [B, F], F = 51
    # The segment under way at frame 0 is known; its duration's cap depends on the next start.
    i0 = np.searchsorted(d.segments, t0_s, side="right") - 1
    s0, tgt0 = d.segments[i0], d.targets[i0]
    prev0 = d.targets[np.maximum(i0 - 1, 0)]
    natural0 = cfg.shift_t0_s + cfg.shift_k_s_per_rad * np.linalg.norm(tgt0 - prev0, axis=-1)
    starts = _future_starts(ses, t0_s, rng, m)                                # [B, M, K]
    kk = starts.shape[-1]
    # New segments' targets: half the prior, half the target nearest the goal (importance).
    speaker = d.speakers[np.maximum(np.searchsorted(d.turn_starts, starts, side="right") - 1, 0)]
    prior = _target_prior(ses, speaker)                                       # [B, M, K, P+1]
    centres = np.concatenate([d.faces, [[style.away_yaw, style.away_pitch]]], 0)  # [P+1, 2]
    centres[0] = np.inf                                          # never looks at itself
    g_clean = goal - d.sway[start_frames + EPISODE_LENGTH - 1]
    nearest = np.argmin(np.linalg.norm(centres[None] - g_clean[:, None], axis=-1), -1)
    in_window = starts <= tw[:, -1, None, None]
    proposal = np.where(in_window[..., None],
                        0.5 * prior + 0.5 * (np.arange(len(centres)) == nearest[:, None, None,
                                                                                  None]),
                        prior)
    u = rng.random(starts.shape)[..., None]
    ids = np.minimum((u > np.cumsum(proposal, -1)).sum(-1), len(centres) - 1)  # [B, M, K]
    log_ratio = np.sum(np.log(np.take_along_axis(prior, ids[..., None], -1)[..., 0]
                              / np.take_along_axis(proposal, ids[..., None], -1)[..., 0]), -1)
    away = ids == len(centres) - 1
    base = np.where(away[..., None], centres[-1], d.faces[np.minimum(ids, len(d.faces) - 1)])
    sd = np.where(away[..., None], np.asarray(AWAY_SD), np.asarray(cfg.target_jitter))
    prev_base = np.concatenate([np.broadcast_to(tgt0[:, None, None], (b, m, 1, 2)),
                                base[:, :, :-1]], 2)
    seg_len = np.diff(np.concatenate([starts, np.full((b, m, 1), 2 * NEVER)], -1), axis=-1)
    dur = np.minimum(cfg.shift_t0_s + cfg.shift_k_s_per_rad *
                     np.linalg.norm(base - prev_base, axis=-1), seg_len)      # [B, M, K]
    dur0 = np.minimum(natural0[:, None], starts[..., 0] - s0[:, None])       # [B, M]
    # Per frame: which segment (0 = the known one), its progress, mean and jitter weights.
    c = (starts[:, :, None, :] <= tw[:, None, :, None]).sum(-1)              # [B, M, F]
    cn = np.maximum(c - 1, 0)
    seg_start = np.where(c == 0, s0[:, None, None], np.take_along_axis(starts, cn, -1))
    seg_dur = np.where(c == 0, dur0[..., None], np.take_along_axis(dur, cn, -1))
    mj = simulator.min_jerk((tw[:, None] - seg_start) / seg_dur)[..., None]   # [B, M, F, 1]
    pick = lambda a: np.take_along_axis(a, np.broadcast_to(cn[..., None], (*cn.shape, 2)), 2)
    new_mean = pick(prev_base) * (1 - mj) + pick(base) * mj
    known = (prev0[:, None, None] + (tgt0 - prev0)[:, None, None] * mj)
    mean = np.where((c == 0)[..., None], known, new_mean)                    # [B, M, F, 2]
    before = tw[:, 0] < s0                          # frame −1 in the segment before: all known
    mean[:, :, 0] = np.where(before[:, None, None],
                             ses.clean[np.maximum(start_frames - 1, 0)][:, None], mean[:, :, 0])
    onehot = np.eye(kk + 1)[:, 1:]                   # row c: j_c's column (c = 0: none)
    coef = (mj * onehot[c] + (1 - mj) * np.eye(kk + 2)[:, 2:][c])            # [B, M, F, K]
    # The recorded frames' likelihood; the jitter integrated out (Gaussian, linear).
    sway = d.sway[start_frames[:, None] + np.arange(-1, EPISODE_LENGTH)]      # [B, F, 2]
    r_prev = (obs_prev - sway[:, 0])[:, None] - mean[:, :, 0]                   # [B, M, 2]
    r0 = (obs0 - sway[:, 1])[:, None] - mean[:, :, 1]
    seen_prev = (start_frames > 0)[:, None]       # a session's first frame has no frame −1
    log_w = log_ratio - 0.5 * (np.where(seen_prev, np.sum(r_prev ** 2, -1), 0.0)
                               + np.sum(r0 ** 2, -1)) / sd_noise ** 2
    a49 = coef[:, :, -1]                                                      # [B, M, K]
    var = np.einsum("bmk,bmka->bma", a49 ** 2, sd ** 2) + sd_noise ** 2       # [B, M, 2]
    resid = g_clean[:, None] - mean[:, :, -1]
    log_w += -0.5 * np.sum(resid ** 2 / var + np.log(var), -1)
    cov = np.einsum("bmfk,bmk,bmka->bmfa", coef, a49, sd ** 2)               # [B, M, F, 2]
    cond = mean + cov * (resid / var)[:, :, None]
    cond_var = np.einsum("bmfk,bmka->bmfa", coef ** 2, sd ** 2) - cov ** 2 / var[:, :, None]
    w, post_mean, post_var, typical, pick_m = _summary(log_w, cond, cond_var, rng)
    rows = np.arange(b)
    # The draw's jitter drawn given the goal (pathwise update).
    jit = rng.standard_normal((b, kk, 2)) * sd[rows, pick_m]
    eps_goal = sd_noise * rng.standard_normal((b, 2))
    a = a49[rows, pick_m]                                                     # [B, K]
    innov = resid[rows, pick_m] - np.einsum("bk,bka->ba", a, jit) - eps_goal
    jit = jit + a[..., None] * sd[rows, pick_m] ** 2 * (innov / var[rows, pick_m])[:, None]
    drawn = mean[rows, pick_m] + np.einsum("bfk,bka->bfa", coef[rows, pick_m], jit)
    return Posterior(mean=post_mean[:, 1:], var=post_var[:, 1:], typical=cond[rows, typical, 1:],
                     drawn=drawn[:, 1:], ess=1.0 / np.sum(w ** 2, 1))


BURN_IN_S = 8.0        # the causal posterior draws the facilitator from this long before frame 0
PAST_TURNS = 12        # the turns up to frame k kept (≥ 8.8 s of them at any turn median)
FUTURE_TURNS = 4       # turns drawn after frame k (each ≥ 0.2 s at 3σ: past frame 49 + 1 s)
TICKS = 16             # dwell-clock ticks drawn from the burn-in's start
SEGMENTS = 24          # segments kept from the burn-in's start


def _turns_after(ses: Session, t_k, rng, m):
    """`(starts [B, M, U], speakers [B, M, U])` the session's turns up to `t_k [B]` (s), as
    they were, then `FUTURE_TURNS` drawn: the turn under way ends after its age, the next
    speakers by `speak_share`; padded with `NEVER` and sorted."""
    cfg, d = ses.cfg, ses.draws
    style = simulator.STYLES[cfg.facilitator_type]
    b = len(t_k)
    med = lambda spk: np.where(spk == 0, style.turn_median_s, cfg.turn_median_s)
    u = np.searchsorted(d.turn_starts, t_k, side="right") - 1
    past = u[:, None] - np.arange(PAST_TURNS)[::-1]
    known_at = np.where(past >= 0, d.turn_starts[np.maximum(past, 0)], -NEVER)
    known_spk = d.speakers[np.maximum(past, 0)]
    spk_now = d.speakers[u]
    end = d.turn_starts[u][:, None] + _lognormal_above(
        rng, med(spk_now)[:, None], cfg.turn_sigma, (t_k - d.turn_starts[u])[:, None], (b, m))
    fac = rng.random((b, m, FUTURE_TURNS)) < style.speak_share
    spk = np.where(fac, 0, rng.integers(1, cfg.num_people, (b, m, FUTURE_TURNS)))
    dur = med(spk) * np.exp(cfg.turn_sigma * rng.standard_normal((b, m, FUTURE_TURNS)))
    starts = end[..., None] + np.concatenate([np.zeros((b, m, 1)), np.cumsum(dur[..., :-1], -1)],
                                             -1)
    all_at = np.concatenate([np.broadcast_to(known_at[:, None], (b, m, PAST_TURNS)), starts], -1)
    all_spk = np.concatenate([np.broadcast_to(known_spk[:, None], (b, m, PAST_TURNS)), spk], -1)
    return all_at, all_spk


def _turns_drawn_before(ses: Session, t0, rng, m):
    """`(starts [B, M, U], speakers [B, M, U])` as `_turns_after(ses, t0)`, but with only the
    speaker holding the floor at `t0 [B]` (s) known: when its turn began and the turns before
    are drawn as the simulator's turns are (i.i.d. speakers by `speak_share`, log-normal
    durations). At a time the process does not know of, the turn under way is length-biased:
    its duration L ~ LogNormal(ln median + σ², σ), the time since it began U · L, U ~ U(0, 1)."""
    cfg, d = ses.cfg, ses.draws
    style = simulator.STYLES[cfg.facilitator_type]
    b = len(t0)
    sigma = cfg.turn_sigma
    med = lambda spk: np.where(spk == 0, style.turn_median_s, cfg.turn_median_s)
    spk_now = d.speakers[np.searchsorted(d.turn_starts, t0, side="right") - 1]
    length = med(spk_now)[:, None] * np.exp(sigma ** 2 + sigma * rng.standard_normal((b, m)))
    age = rng.random((b, m)) * length
    began = t0[:, None] - age
    fac = rng.random((b, m, PAST_TURNS - 1)) < style.speak_share
    before = np.where(fac, 0, rng.integers(1, cfg.num_people, (b, m, PAST_TURNS - 1)))
    dur = med(before) * np.exp(sigma * rng.standard_normal(before.shape))
    past_at = began[..., None] - np.cumsum(dur, -1)[..., ::-1]               # earliest first
    fac = rng.random((b, m, FUTURE_TURNS)) < style.speak_share
    spk = np.where(fac, 0, rng.integers(1, cfg.num_people, (b, m, FUTURE_TURNS)))
    dur = med(spk) * np.exp(sigma * rng.standard_normal((b, m, FUTURE_TURNS)))
    end = began + length
    after = end[..., None] + np.concatenate([np.zeros((b, m, 1)),
                                             np.cumsum(dur[..., :-1], -1)], -1)
    starts = np.concatenate([past_at, began[..., None], after], -1)
    speakers = np.concatenate([before[..., ::-1],
                               np.broadcast_to(spk_now[:, None, None], (b, m, 1)), spk], -1)
    return starts, speakers


def _speaker_at(turn_at, turn_spk, t):
    """`[B, M, N]` who holds the floor at times `t [B, M, N]` on each sample's turns."""
    i = (turn_at[..., None, :] <= t[..., None]).sum(-1) - 1
    return np.take_along_axis(turn_spk, np.maximum(i, 0), -1)


def causal_posterior(ses: Session, start_frames, obs_prev, obs0, goal, k: int, rng, m,
                     predict=None, past_turns: str = "known") -> Posterior:
    """The posterior of the facilitator's head on the frames `predict` (default `(k,)`) of
    episodes starting at `start_frames [B]`, given only what a causal policy can know on frame
    `k` (the module doc's Π_k): the session's turns up to frame k, the recorded gaze
    `obs_prev`, `obs0` (frames −1, 0) and `goal` (frame 49) `[B, 2]` (rad). The facilitator is
    drawn afresh from `BURN_IN_S` before frame 0 (a segment and a clock tick there) on the
    turns, the later turns drawn too.

    `past_turns`: "known" (the session's turns before frame 0 as they were) or "drawn" (k = 0
    only: only who holds the floor on frame 0 is known, as in an episode's observation; when
    that turn began and the turns before are drawn, `_turns_drawn_before`).

    Returns a `Posterior` of the noiseless head (sway not added) on the frames `predict`, with
    `usable [B]`: how many samples agree with the shift under way on frame 0."""
    if past_turns not in ("known", "drawn") or (past_turns == "drawn" and k != 0):
        raise ValueError(f"past_turns must be 'known', or 'drawn' with k = 0; got "
                         f"{past_turns!r} with k = {k}")
    cfg, d = ses.cfg, ses.draws
    style = simulator.STYLES[cfg.facilitator_type]
    fps, sd_noise = cfg.fps, cfg.noise_std
    b = len(start_frames)
    t0 = start_frames / fps
    t_b = np.maximum(t0 - BURN_IN_S, 0.0)
    turn_at, turn_spk = (_turns_after(ses, t0 + k / fps, rng, m) if past_turns == "known"
                         else _turns_drawn_before(ses, t0, rng, m))          # [B, M, U]
    # Re-orientations after every turn change since shortly before t_b; ticks from t_b.
    lo_lat, hi_lat = cfg.reorient_latency_s
    lat = rng.uniform(lo_lat, hi_lat, turn_at.shape)
    on = (rng.random(turn_at.shape) < cfg.reorient_prob) & (turn_at + lat > t_b[:, None, None])
    at_start = (t_b == 0)[:, None, None]        # from the session's start: its first is dropped
    first = on & (np.cumsum(on, -1) == 1)
    reorient = np.where(on & ~(at_start & first), turn_at + lat, NEVER)
    dwell = style.dwell_median_s * np.exp(cfg.dwell_sigma * rng.standard_normal((b, m, TICKS)))
    ticks = t_b[:, None, None] + np.cumsum(dwell, -1)
    cand = np.sort(np.concatenate([np.broadcast_to(t_b[:, None, None], (b, m, 1)), ticks,
                                   reorient], -1), -1)
    keep = np.concatenate([np.ones((b, m, 1), bool),
                           np.diff(cand, axis=-1) >= cfg.min_segment_s], -1)
    starts = np.sort(np.where(keep, cand, NEVER), -1)[..., :SEGMENTS]         # [B, M, K]
    kk = starts.shape[-1]
    seg = np.arange(kk)
    # A shift under way on frame 0 is given (its start, where from and where to; x(−1), x(0)
    # all but give it, and drawing it would leave a sample in thousands): samples whose last
    # start before frame 0 lies within a frame of it are kept, moved onto it. On an episode
    # without one, samples with one are dropped.
    i0 = np.searchsorted(d.segments, t0, side="right") - 1
    s0, tgt0, prev0 = d.segments[i0], d.targets[i0], d.targets[np.maximum(i0 - 1, 0)]
    nxt = np.where(i0 + 1 < len(d.segments), d.segments[np.minimum(i0 + 1, len(d.segments) - 1)],
                   NEVER)
    moving = (t0 - s0) < np.minimum(cfg.shift_t0_s + cfg.shift_k_s_per_rad *
                                    np.linalg.norm(tgt0 - prev0, axis=-1), nxt - s0)
    c0 = (starts <= t0[:, None, None]).sum(-1) - 1                           # [B, M]
    near = np.abs(np.take_along_axis(starts, c0[..., None], -1)[..., 0] - s0[:, None]) <= 1 / fps
    fix = moving[:, None] & near
    starts = np.where(fix[..., None] & (seg == c0[..., None]), s0[:, None, None], starts)
    # The observed frames −1, 0, 49, then those predicted, and the segment each falls in.
    predict = (k,) if predict is None else tuple(predict)
    offsets = np.array([-1, 0, EPISODE_LENGTH - 1, *predict])
    frames = start_frames[:, None] + offsets
    tf = np.broadcast_to((frames / fps)[:, None], (b, m, len(offsets)))
    c = np.maximum((starts[..., None, :] <= tf[..., None]).sum(-1) - 1, 0)   # [B, M, F]
    # Targets: the style's prior given the speaker; the segments under way on frames 0 and 49
    # drawn half at the target nearest the recorded gaze there (importance-weighted back).
    speaker = _speaker_at(turn_at, turn_spk, starts)
    prior = _target_prior(ses, speaker)                                      # [B, M, K, P+1]
    centres = np.concatenate([d.faces, [[style.away_yaw, style.away_pitch]]], 0)
    centres[0] = np.inf
    sway = d.sway[np.maximum(frames, 0)]                                     # [B, 4, 2]
    y = np.stack([obs_prev, obs0, goal], 1) - sway[:, :3]                    # [B, 3, 2]
    near = np.argmin(np.linalg.norm(centres[None, None] - y[:, 1:, None], axis=-1), -1)
    hint = ((seg == c[..., 1, None])[..., None] * (np.arange(len(centres)) == near[:, None, None,
                                                                               None, 0])
            + (seg == c[..., 2, None])[..., None] * (np.arange(len(centres)) == near[:, None,
                                                                                  None, None, 1]))
    n_hint = hint.sum(-1, keepdims=True)
    proposal = np.where(n_hint > 0, 0.5 * prior + 0.5 * hint / np.maximum(n_hint, 1), prior)
    u = rng.random(starts.shape)[..., None]
    ids = np.minimum((u > np.cumsum(proposal, -1)).sum(-1), len(centres) - 1)
    take = lambda a: np.take_along_axis(a, ids[..., None], -1)[..., 0]
    log_w = np.sum(np.log(take(prior) / take(proposal)), -1)
    away = ids == len(centres) - 1
    base = np.where(away[..., None], centres[-1], d.faces[np.minimum(ids, len(d.faces) - 1)])
    sd2 = np.where(away[..., None], np.asarray(AWAY_SD), np.asarray(cfg.target_jitter)) ** 2
    at_c0 = (fix[..., None] & (seg == c0[..., None]))[..., None]
    before_c0 = (fix[..., None] & (seg == c0[..., None] - 1))[..., None]
    base = np.where(at_c0, tgt0[:, None, None], np.where(before_c0, prev0[:, None, None], base))
    sd2 = np.where(at_c0 | before_c0, 0.0, sd2)
    prev_base = np.concatenate([base[:, :, :1], base[:, :, :-1]], 2)
    seg_len = np.diff(np.concatenate([starts, np.full((b, m, 1), 2 * NEVER)], -1), axis=-1)
    dur = np.minimum(cfg.shift_t0_s + cfg.shift_k_s_per_rad *
                     np.linalg.norm(base - prev_base, axis=-1), seg_len)
    shifting = (t0[:, None] - np.take_along_axis(starts, c0[..., None], -1)[..., 0]
                < np.take_along_axis(dur, c0[..., None], -1)[..., 0])
    usable = np.where(moving[:, None], fix, ~shifting)
    log_w = np.where(usable, log_w, -1e30)
    mj = simulator.min_jerk((tf - np.take_along_axis(starts, c, -1))
                            / np.take_along_axis(dur, c, -1))                # [B, M, 4]
    cp = np.maximum(c - 1, 0)
    eye = np.eye(kk)
    coef = (1 - mj)[..., None] * eye[cp] + mj[..., None] * eye[c]            # [B, M, 4, K]
    mean = np.einsum("bmfk,bmka->bmfa", coef, base)                          # [B, M, F, 2]
    c_o, c_p = coef[:, :, :3], coef[:, :, 3:]
    c_oo = np.einsum("bmok,bmka,bmqk->bmaoq", c_o, sd2, c_o) + sd_noise ** 2 * np.eye(3)
    # A session's first frame has no frame −1: its observation is dropped (a huge variance).
    c_oo[..., 0, 0] += np.where(start_frames == 0, 1e6, 0.0)[:, None, None]
    resid = (y[:, None] - mean[:, :, :3]).transpose(0, 1, 3, 2)              # [B, M, 2, 3]
    alpha = np.linalg.solve(c_oo, resid[..., None])[..., 0]
    _, logdet = np.linalg.slogdet(c_oo)
    log_w += -0.5 * np.sum(np.sum(resid * alpha, -1) + logdet, -1)
    c_po = np.einsum("bmpk,bmka,bmok->bmapo", c_p, sd2, c_o)                 # [B, M, 2, P, 3]
    cond = mean[:, :, 3:] + np.einsum("bmapo,bmao->bmpa", c_po, alpha)      # [B, M, P, 2]
    gain = np.linalg.solve(c_oo[:, :, :, None], c_po[..., None])[..., 0]      # [B, M, 2, P, 3]
    cond_var = (np.einsum("bmpk,bmka->bmpa", c_p ** 2, sd2)
                - np.einsum("bmapo,bmapo->bmpa", c_po, gain))
    w, post, var, typical, pick = _summary(log_w, cond, cond_var, rng)
    rows = np.arange(b)
    # The draw's jitter drawn given the three frames (pathwise update).
    s2 = sd2[rows, pick]                                                     # [B, K, 2]
    jit = rng.standard_normal(s2.shape) * np.sqrt(s2)
    a_o = c_o[rows, pick]                                                    # [B, 3, K]
    innov = (resid[rows, pick] - np.einsum("bok,bka->bao", a_o, jit)
             - sd_noise * rng.standard_normal((b, 2, 3)))
    upd = np.linalg.solve(c_oo[rows, pick], innov[..., None])[..., 0]        # [B, 2, 3]
    jit = jit + s2 * np.einsum("bok,bao->bka", a_o, upd)
    drawn = mean[rows, pick, 3:] + np.einsum("bpk,bka->bpa", c_p[rows, pick], jit)
    return Posterior(mean=post, var=var, typical=cond[rows, typical], drawn=drawn,
                     ess=1.0 / np.sum(w ** 2, 1), usable=usable.sum(1))
