"""What a decisive shift's timing is worth (docs/gaze_study.md §D1): NumPy, no training.

On fold 0's held-out sessions (s01, s04, s06; 768 episodes drawn with seed 0 of the stride-10
episodes), one minimum-jerk shift start → goal (0.25 s + 0.22 s/rad · amplitude, the
simulator's timing) whose onset is

* the human's own first onset (`oracle first onset`; the shifts of `primitives.shift_extents`),
* given by a causal stopping rule: launch at the first frame k where a logistic model of
  P(the human's first shift has begun by k | what is known at k) reaches a threshold — fitted
  on fold 0's training sessions; features (one-hot bins): k, frames since the human's last shift
  before the episode + k, frames since the speaker last changed (over the session), the
  start → goal amplitude, whether the goal is on a face and on the current speaker's (and that
  × the speaker's age), whether the facilitator speaks, and the start velocity (its speed, and
  whether it points at the goal, × k),
* a fixed frame,

beside the causal conditional mean (no decisive shift: on each frame k the start + the fraction
of the start → goal displacement the human has covered by k, predicted from the same features
at k by a ridge regression weighted by the squared displacement, fitted on the training
sessions, pooled over frames or one fit per frame — an estimate of the best R² any policy with
these cues reaches, hedging or not; also on all of fold 0's held-out episodes), the scripted
ramp and min-jerk, and the oracle with N(0, σ²) micro-motion per frame and
axis (what SPARC makes of it). A shift not begun by the deadline (49 − its duration) starts there.

Then the human's own two-shift plan (`shifts.plans`: T1, L1, T2, what the `shift_plan` action
learns) executed as `policy.shift_policy` executes a plan, with σ = 0.003: from rest and landing
at rest; with a shift under way at frame 0 continued (`design.continue_start`); and with a
late last shift passing the goal in flight on frame 49 as well (`design.end_in_flight`).

    python -m experiments.gaze.shift_bounds
"""

from __future__ import annotations

import numpy as np

from data_prep.gaze.simulator import default_corpus
from data_prep.gaze.windows import make_episodes
from ibc_jax.tasks.gaze import evaluation, primitives, shifts
from ibc_jax.tasks.gaze.episodes import Episodes
from ibc_jax.tasks.gaze.policy import CONTINUE_SPEED, CONTINUE_WITHIN, IN_FLIGHT_PHASE, SNAP

FPS = 30.0
TEST = ("s01", "s04", "s06")  # fold 0 of paper_2fold holds these out


def _session_cues(table, eps):
    """Frames since the facilitator's last shift at each episode's start `[E]` and since the
    speaker last changed on each frame `[E, 50]` (over the whole session: causal)."""
    f = table.facilitator_person
    t = np.arange(table.num_frames)
    v = table.valid[:, f]
    x = np.stack([np.interp(t, t[v], table.yaw[v, f]), np.interp(t, t[v], table.pitch[v, f])], -1)
    _, off = primitives.shift_extents(x, FPS)
    end = np.zeros(len(x), bool)
    end[np.clip(off, 0, len(x) - 1)] = True
    last_end = np.maximum.accumulate(np.where(end, t, -10 ** 6))
    spk = table.speaking
    change = np.r_[False, (spk[1:] != spk[:-1]).any(-1)]
    last_change = np.maximum.accumulate(np.where(change, t, -10 ** 6))
    idx = eps.start[:, None] + np.arange(50)
    return (eps.start - last_end[eps.start]).astype(float), (idx - last_change[idx]).astype(float)


def _load(test: bool):
    parts = []
    for name, table, _ in default_corpus(30_000):
        if name.startswith(TEST) == test:
            eps, _ = make_episodes(table, stride=10)
            parts.append((eps, *_session_cues(table, eps)))
    return (Episodes.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]))


def first_onsets(fac) -> np.ndarray:
    """`[E]` the first onset of a shift of at least 0.1 rad (inf: none)."""
    out = np.full(len(fac), np.inf)
    for e, x in enumerate(fac):
        on, off = primitives.shift_extents(x, FPS)
        big = [a for a, b in zip(on, off, strict=True) if np.linalg.norm(x[b] - x[a]) > 0.1]
        if big:
            out[e] = big[0]
    return out


def _bins(x, edges):
    return np.eye(len(edges) + 1)[np.searchsorted(edges, x)]


def features(eps, since_shift, since_change) -> np.ndarray:
    """`[E, 50, F]` the stopping rule's causal features (module doc)."""
    e = len(eps)
    k = np.broadcast_to(np.arange(50), (e, 50))
    amp = np.linalg.norm(eps.goal - eps.fac[:, 0], axis=-1)
    d_goal = np.linalg.norm(eps.faces - eps.goal[:, None, None], axis=-1)       # [E, 50, 5]
    goal_spk = ((d_goal < 0.25) & (eps.speaking[..., 1:] > 0)).any(-1)
    v0 = eps.vel[:, 0]
    sp0 = np.linalg.norm(v0, axis=-1)
    d = eps.goal - eps.fac[:, 0]
    cos = np.sum(v0 * d, -1) / np.maximum(sp0 * np.linalg.norm(d, axis=-1), 1e-9)
    cols = [_bins(k, [4, 8, 12, 16, 20, 24, 28, 32, 36, 40, 44]),
            _bins(since_shift[:, None] + k, [10, 20, 30, 40, 50, 60, 80, 100, 140]),
            _bins(since_change, [4, 8, 12, 16, 20, 24, 28, 36, 48, 70]),
            _bins(np.broadcast_to(amp[:, None], k.shape), [0.05, 0.1, 0.2, 0.4, 0.7]),
            (d_goal.min(-1) < 0.25)[..., None], goal_spk[..., None],
            (eps.speaking[..., 0] > 0)[..., None],
            goal_spk[..., None] * _bins(since_change, [4, 8, 12, 16, 20, 24, 28, 36]),
            np.broadcast_to(_bins(sp0, [0.1, 0.25, 0.5, 1.0, 2.0])[:, None], (e, 50, 6)),
            ((sp0 > 0.25) & (cos > 0.5))[:, None, None] * _bins(k, [2, 4, 8, 12])]
    return np.concatenate([np.broadcast_to(np.asarray(c, float), (e, 50, c.shape[-1]))
                           for c in cols], -1)


def fit_logistic(x, y, steps=300, lr=1.0, l2=1e-3):
    """Full-batch gradient descent on the mean logistic loss + l2 · ‖w‖² / 2."""
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        p = 1 / (1 + np.exp(-(x @ w + b)))
        w -= lr * (x.T @ (p - y) / len(y) + l2 * w)
        b -= lr * np.mean(p - y)
    return w, b


def fit_fraction(x, frac, weight, l2=1e-2):
    """Weighted ridge regression of `frac [N]` on `x [N, F]` (weights `[N]`): `(w, b)`."""
    xb = np.concatenate([x, np.ones((len(x), 1))], -1) * np.sqrt(weight)[:, None]
    yb = frac * np.sqrt(weight)
    reg = l2 * np.eye(xb.shape[1])
    reg[-1, -1] = 0.0
    wb = np.linalg.solve(xb.T @ xb + reg, xb.T @ yb)
    return wb[:-1], wb[-1]


def progress(eps) -> tuple[np.ndarray, np.ndarray]:
    """`([E, 50] the fraction of the start → goal displacement the human's gaze has covered on
    each frame, its projection; [E] the squared start → goal distance, rad²)`."""
    d = eps.goal - eps.fac[:, 0]
    d2 = np.sum(d * d, -1)
    frac = np.sum((eps.fac - eps.fac[:, :1]) * d[:, None], -1) / np.maximum(d2, 1e-12)[:, None]
    return frac, d2


def _leg(origin, target, onset, timing, last_leg, end_in_flight, frames=None):
    """One shift per episode `[E]` from `origin` to `target` (`[E, 2]`) planned at `onset`: its
    (landing, onset, duration) as the policy executes it — begun at the latest at its deadline,
    or, the last leg with `end_in_flight`, passing `target` on frame 49 in flight; `frames`: its
    duration where known (else the timing's, from rest)."""
    dur = (np.ceil(timing.frames(np.linalg.norm(target - origin, axis=-1), FPS))
           if frames is None else frames)
    fly = end_in_flight & last_leg & (onset > 49 - dur) & (onset < 49)
    phase = np.clip((49 - onset) / dur, IN_FLIGHT_PHASE, 1.0)
    landing = np.where(fly[:, None], primitives.in_flight_landing(origin, target, phase), target)
    start = np.where(fly, 49 - phase * dur, np.minimum(onset, 49 - dur))
    return landing, start, dur


def execute_plans(eps, plan, timing, continue_start=False, end_in_flight=False, sigma=0.003):
    """`[E, 50, 2]` the plans `[E, 4]` (T1, L1 yaw / pitch, T2; frames, rad) executed as
    `policy.shift_policy` does (two legs when L1 is more than `SNAP` from the goal and T2 falls
    in the episode, else one to the goal), plus N(0, σ²) per frame and axis after frame 0."""
    x0, goal = eps.fac[:, 0], eps.goal
    t1, mid, t2 = plan[:, 0], plan[:, 1:3], plan[:, 3]
    two = (np.linalg.norm(mid - goal, axis=-1) > SNAP) & (t2 < 49) & (t1 < t2)
    first = np.where(two[:, None], mid, goal)
    t1 = np.where(t1 < 49, t1, 99.0)
    v0 = eps.vel[:, 0] / FPS
    dur1 = np.ceil(timing.frames(np.linalg.norm(first - x0, axis=-1), FPS))
    under_way = np.zeros(len(x0), bool)
    if continue_start:
        under_way = ((np.linalg.norm(v0, axis=-1) > CONTINUE_SPEED / FPS)
                     & (np.sum(v0 * (first - x0), -1) > 0) & (t1 <= CONTINUE_WITHIN))
        dur1 = np.where(under_way, primitives.continuation_frames(x0, first, v0, dur1), dur1)
        t1 = np.where(under_way, 0.0, t1)
    land1, on1, dur1 = _leg(x0, first, t1, timing, ~two, end_in_flight, frames=dur1)
    vel = np.where(under_way[:, None], v0, 0.0)
    land2, on2, dur2 = _leg(first, goal, np.maximum(t2, on1 + dur1), timing, two, end_in_flight)
    k = np.arange(50)[None, :]
    leg1 = primitives.shift_position(x0[:, None], land1[:, None], on1[:, None], dur1[:, None], k,
                                     start_velocity=vel[:, None])
    leg2 = primitives.shift_position(first[:, None], land2[:, None], on2[:, None],
                                     dur2[:, None], k)
    traj = np.where((two[:, None] & (k >= on2[:, None]))[..., None], leg2, leg1)
    if sigma:
        traj = traj + sigma * np.random.default_rng(1).standard_normal(traj.shape)
        traj[:, 0] = x0
    return traj


def main():
    train, s_tr, c_tr = _load(test=False)
    every, s_all, c_all = _load(test=True)
    test, s_te, c_te = every, s_all, c_all
    sel = np.sort(np.random.default_rng(0).choice(len(test), 768, replace=False))
    test, s_te, c_te = test.take(sel), s_te[sel], c_te[sel]
    x = features(train, s_tr, c_tr)
    y = (np.arange(50)[None] >= first_onsets(train.fac)[:, None]).astype(float)
    w, b = fit_logistic(x.reshape(-1, x.shape[-1]), y.reshape(-1))
    p = 1 / (1 + np.exp(-(features(test, s_te, c_te) @ w + b)))                  # [E, 50]
    x0, goal = test.fac[:, 0], test.goal
    dur = np.ceil(primitives.ShiftTiming().frames(np.linalg.norm(goal - x0, axis=-1), FPS))
    deadline = 49 - dur

    def shift(onset, sigma=0.0):
        tau = (np.arange(50)[None] - np.minimum(onset, deadline)[:, None]) / dur[:, None]
        traj = x0[:, None] + (goal - x0)[:, None] * primitives.min_jerk(tau)[..., None]
        if sigma:
            traj = traj + sigma * np.random.default_rng(1).standard_normal(traj.shape)
            traj[:, 0] = x0
        return traj

    frac, d2 = progress(train)
    frac = np.clip(frac, -0.5, 1.5)
    wf, bf = fit_fraction(x.reshape(-1, x.shape[-1]), frac.reshape(-1), np.repeat(d2, 50))
    per_frame = [fit_fraction(x[:, k], frac[:, k], d2) for k in range(50)]

    def hedged(eps, feats, pooled=True):   # the start + the predicted fraction of the way
        g = (feats @ wf + bf if pooled else
             np.stack([feats[:, k] @ w + b for k, (w, b) in enumerate(per_frame)], 1))
        g[:, 0], g[:, -1] = 0.0, 1.0   # the start and the goal are given
        return eps.fac[:, :1] + (eps.goal - eps.fac[:, 0])[:, None] * g[..., None]

    test_feats = features(test, s_te, c_te)
    first = first_onsets(test.fac)
    scripted = evaluation.baseline_rows(test, ("ramp", "min_jerk"))
    rows = [("human", test.fac), ("ramp", scripted["ramp"]),
            ("min-jerk over the episode", scripted["min_jerk"]),
            ("causal conditional mean (hedged, no decisive shift)", hedged(test, test_feats)),
            ("… one fit per frame", hedged(test, test_feats, pooled=False)),
            ("oracle first onset", shift(np.where(np.isfinite(first), first, 99)))]
    for th in (0.4, 0.5, 0.6, 0.7):
        rows.append((f"causal rule, P >= {th}",
                     shift(np.where((p >= th).any(1), np.argmax(p >= th, 1), 99))))
    rows += [(f"one shift at frame {t}", shift(np.full(len(test), float(t)))) for t in (12, 18)]
    rows += [(f"oracle first onset, σ = {s}", shift(np.where(np.isfinite(first), first, 99), s))
             for s in (0.002, 0.003, 0.004)]
    plans, timing = shifts.plans(test.fac, FPS), primitives.ShiftTiming()
    rows += [("oracle plan, from rest", execute_plans(test, plans, timing)),
             ("oracle plan, start continued", execute_plans(test, plans, timing, True)),
             ("oracle plan, continued, ends in flight",
              execute_plans(test, plans, timing, True, True))]
    print("| policy | ASM | R² pitch / yaw | SPARC pitch / yaw | shifts / episode | dwell median "
          "(s) | dwell W1 (s) | shift amp. W1 (rad) |\n|---|---|---|---|---|---|---|---|")
    for name, traj in rows:
        r = traj if isinstance(traj, dict) else evaluation.score(traj, test)
        print(f"| {name} | {r['asm']:.2f} | {r['r2_pitch']:.2f} / {r['r2_yaw']:.2f} | "
              f"{r['sparc_pitch']:.2f} / {r['sparc_yaw']:.2f} | {r['shifts_per_episode']:.2f} | "
              f"{r['dwell_median_s']:.2f} | {r['dwell_w1_s']:.2f} | "
              f"{r['shift_amp_w1_rad']:.2f} |")
    rs = {"causal conditional mean": evaluation.score(hedged(every, features(every, s_all, c_all)),
                                                      every),
          **evaluation.baseline_rows(every, ("ramp", "min_jerk"))}
    print(f"\nAll {len(every)} held-out episodes, R² pitch / yaw: " + "; ".join(
        f"{n} {r['r2_pitch']:.3f} / {r['r2_yaw']:.3f}" for n, r in rs.items()))


if __name__ == "__main__":
    main()
