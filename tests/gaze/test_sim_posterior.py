"""The simulator's posterior `data_prep.gaze.sim_posterior` (docs/gaze_study.md §D8)."""

from types import SimpleNamespace

import numpy as np
import pytest

from data_prep.gaze import sim_posterior as sp
from data_prep.gaze import simulator
from data_prep.gaze.windows import make_episodes


def test_the_target_prior_is_the_simulators_choice():
    cfg = simulator.SimConfig(num_people=6, facilitator_type="music_teacher")
    style = simulator.STYLES[cfg.facilitator_type]
    angles = simulator.look_at_angles(simulator.seat_azimuths(6), None, cfg.seat_radius_m)
    rng = np.random.default_rng(0)
    n = 60_000
    turn_starts = np.arange(n, dtype=float)
    speakers = rng.integers(0, 6, n)
    _, ids = simulator._targets(cfg, style, 0, turn_starts + 0.5, turn_starts, speakers, angles,
                                rng)
    prior = sp._target_prior(SimpleNamespace(cfg=cfg), speakers)        # [n, 7]
    for spk in range(6):
        rows = speakers == spk
        seen = np.bincount(np.where(ids[rows] < 0, 6, ids[rows]), minlength=7) / rows.sum()
        np.testing.assert_allclose(seen, prior[rows][0], atol=0.02)
        assert prior[rows][0][0] == 0.0                              # never at itself


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_next_segment_start_is_calibrated(seed):
    """The probability integral transform of the session's actual next segment start under
    `_future_starts` is uniform (starts 4 s apart, so nearly independent)."""
    cfg = simulator.SimConfig(num_people=4, num_frames=36_000, facilitator_type="teacher")
    ses = sp.Session.replay(cfg, seed)
    t0 = np.arange(5.0, 1190.0, 4.0) + np.random.default_rng(seed).uniform(0, 1, 297)
    starts = sp._future_starts(ses, t0, np.random.default_rng(seed + 10), 1000)
    segs = ses.draws.segments
    for n in (0, 1):
        actual = segs[np.searchsorted(segs, t0, side="right") + n]
        pit = np.sort((starts[..., n] < actual[:, None]).mean(1))
        ks = np.max(np.abs(pit - (np.arange(1, len(pit) + 1) - 0.5) / len(pit)))
        assert ks < 0.12, (n, ks)


def test_a_deterministic_clock_gives_the_exact_posterior():
    """No re-orientations and a clock that ticks every 2.2 s: the shift's timing is known, the
    goal gives its target, and the posterior mean is that shift landing at the jitter's
    posterior mean (computed here by hand)."""
    cfg = simulator.SimConfig(num_people=6, num_frames=3000, facilitator_type="musician",
                              dwell_sigma=1e-6, reorient_prob=0.0)
    ses = sp.Session.replay(cfg, 3)
    d = ses.draws
    table, _ = simulator.simulate_session(cfg, seed=3)
    eps, _ = make_episodes(table, stride=1)
    n, i = next((n, np.flatnonzero(eps.start == np.ceil(d.segments[n] * 30) - 10)[0])
                for n in range(1, len(d.segments))
                if np.linalg.norm(d.targets[n] - d.targets[n - 1]) > 0.3
                and np.any(eps.start == np.ceil(d.segments[n] * 30) - 10))
    tick = d.segments[n]
    ep = eps.take(np.array([i]))
    s = int(ep.start[0])
    prev = ep.fac[:, 0] - ep.vel[:, 0] / 30.0
    post = sp.posterior(ses, np.array([s]), prev, ep.fac[:, 0], ep.goal,
                        np.random.default_rng(0), 512)
    np.testing.assert_allclose(post.mean[0, :9], ses.clean[s:s + 9], atol=1e-9)  # known
    g = ep.goal[0] - d.sway[s + 49]
    base = d.faces[d.target_ids[n]] if d.target_ids[n] >= 0 else np.array(
        [simulator.STYLES["musician"].away_yaw, simulator.STYLES["musician"].away_pitch])
    sd2 = np.square(cfg.target_jitter if d.target_ids[n] >= 0 else sp.AWAY_SD)
    landing = base + sd2 / (sd2 + cfg.noise_std ** 2) * (g - base)
    start = d.targets[n - 1]
    dur = cfg.shift_t0_s + cfg.shift_k_s_per_rad * np.linalg.norm(base - start)
    t = (s + np.arange(50)) / 30.0
    want = start + (landing - start) * simulator.min_jerk((t - tick) / dur)[:, None]
    np.testing.assert_allclose(post.mean[0, 9:], want[9:], atol=2e-4)
    np.testing.assert_allclose(post.typical[0], post.mean[0], atol=2e-4)
    assert np.all(post.var[0] < 1e-4)


def test_the_turns_after_frame_k_are_drawn_and_those_before_kept():
    cfg = simulator.SimConfig(num_people=4, num_frames=9000, facilitator_type="teacher")
    ses = sp.Session.replay(cfg, 2)
    d = ses.draws
    t_k = np.array([40.0, 150.0, 251.3])
    at, spk = sp._turns_after(ses, t_k, np.random.default_rng(0), 64)
    for i, t in enumerate(t_k):
        past = d.turn_starts <= t
        real = at[i] > -sp.NEVER / 2
        known = real & (at[i] <= t)
        np.testing.assert_array_equal(at[i][known].reshape(64, -1)[0],
                                      d.turn_starts[past][-known[0].sum():])
        np.testing.assert_array_equal(spk[i][known].reshape(64, -1)[0],
                                      d.speakers[past][-known[0].sum():])
        drawn = at[i][:, sp.PAST_TURNS:]
        assert np.all(drawn > t) and np.all(np.diff(drawn, axis=-1) > 0)
        assert np.std(drawn[:, 0]) > 0.1                  # the current turn's end is drawn


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_turn_of_unknown_start_is_drawn_as_the_sessions_are(seed):
    """With only the speaker on frame 0 known, the drawn time since its turn began is
    distributed as the session's actual one at times the turns do not know of: the probability
    integral transform of the actual age is uniform (KS < 0.1 on 297 times 12 s apart; drawing
    the turn's length without the length bias gives 0.16–0.20); the drawn turns are ordered and
    the turn under way is the known speaker's."""
    cfg = simulator.SimConfig(num_people=6, num_frames=108_000, facilitator_type="music_teacher")
    ses = sp.Session.replay(cfg, seed)
    d = ses.draws
    rng = np.random.default_rng(seed + 20)
    t0 = np.arange(20.0, 3580.0, 12.0) + rng.uniform(0, 1, 297)
    at, spk = sp._turns_drawn_before(ses, t0, rng, 1000)
    i = np.searchsorted(d.turn_starts, t0, side="right") - 1
    assert np.all(np.diff(at, axis=-1) > 0)
    now = sp.PAST_TURNS - 1
    np.testing.assert_array_equal(spk[:, 0, now], d.speakers[i])
    assert np.all(at[..., now] <= t0[:, None]) and np.all(at[..., now + 1] > t0[:, None])
    drawn_age = t0[:, None] - at[..., now]
    pit = np.sort((drawn_age < (t0 - d.turn_starts[i])[:, None]).mean(1))
    ks = np.max(np.abs(pit - (np.arange(1, len(pit) + 1) - 0.5) / len(pit)))
    assert ks < 0.1, ks
    with pytest.raises(ValueError, match="past_turns"):
        sp.causal_posterior(ses, np.array([600]), np.zeros((1, 2)), np.zeros((1, 2)),
                            np.zeros((1, 2)), 4, rng, 16, past_turns="drawn")
