"""The simulator's posterior of `experiments.gaze.bayes_ceiling` (docs/gaze_study.md §D8)."""

from types import SimpleNamespace

import numpy as np
import pytest

from data_prep.gaze import simulator
from data_prep.gaze.windows import make_episodes
from experiments.gaze import bayes_ceiling as bc
from ibc_jax.tasks.gaze import evaluation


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
    prior = bc._target_prior(SimpleNamespace(cfg=cfg), speakers)        # [n, 7]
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
    ses = bc.Session.replay(cfg, seed)
    t0 = np.arange(5.0, 1190.0, 4.0) + np.random.default_rng(seed).uniform(0, 1, 297)
    starts = bc._future_starts(ses, t0, np.random.default_rng(seed + 10), 1000)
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
    ses = bc.Session.replay(cfg, 3)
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
    post = bc.posterior(ses, np.array([s]), prev, ep.fac[:, 0], ep.goal,
                        np.random.default_rng(0), 512)
    np.testing.assert_allclose(post.mean[0, :9], ses.clean[s:s + 9], atol=1e-9)  # known
    g = ep.goal[0] - d.sway[s + 49]
    base = d.faces[d.target_ids[n]] if d.target_ids[n] >= 0 else np.array(
        [simulator.STYLES["musician"].away_yaw, simulator.STYLES["musician"].away_pitch])
    sd2 = np.square(cfg.target_jitter if d.target_ids[n] >= 0 else bc.AWAY_SD)
    landing = base + sd2 / (sd2 + cfg.noise_std ** 2) * (g - base)
    start = d.targets[n - 1]
    dur = cfg.shift_t0_s + cfg.shift_k_s_per_rad * np.linalg.norm(base - start)
    t = (s + np.arange(50)) / 30.0
    want = start + (landing - start) * simulator.min_jerk((t - tick) / dur)[:, None]
    np.testing.assert_allclose(post.mean[0, 9:], want[9:], atol=2e-4)
    np.testing.assert_allclose(post.typical[0], post.mean[0], atol=2e-4)
    assert np.all(post.var[0] < 1e-4)


def test_the_posterior_mean_bounds_every_path_on_a_session():
    """On a short session's episodes the posterior mean scores above the most typical and the
    re-drawn human path and above the ramp; the drawn path shifts about as often as the human;
    the human's error is about the posterior's own variance."""
    cfg = simulator.SimConfig(num_people=6, num_frames=9000, facilitator_type="teacher")
    table, _ = simulator.simulate_session(cfg, seed=11)
    eps, _ = make_episodes(table, stride=10)
    eps = eps.take(np.arange(0, len(eps), 7))
    paths = bc.ceiling_paths(bc.Session.replay(cfg, 11), eps, np.random.default_rng(0), 256)
    r2 = {k: evaluation.score(paths[k], eps) for k in
          ("posterior mean", "most typical human path", "best single shift", "re-drawn human")}
    ramp = evaluation.baseline_rows(eps, ("ramp",))["ramp"]
    human = evaluation.score(eps.fac, eps)
    for axis in ("r2_pitch", "r2_yaw"):
        best = r2["posterior mean"][axis]
        assert best > r2["most typical human path"][axis] - 0.01
        assert best > r2["best single shift"][axis] - 0.01
        assert best > r2["re-drawn human"][axis] + 0.05
        assert best > ramp[axis] + 0.03
    assert abs(r2["re-drawn human"]["shifts_per_episode"] - human["shifts_per_episode"]) < 0.25
    assert 0.6 < bc.calibration(paths, eps) < 1.6
    assert r2["best single shift"]["asm"] == 1.0 and r2["best single shift"]["shifts_per_episode"] < 1.01
    np.testing.assert_array_equal(paths["posterior mean"][:, 0], eps.fac[:, 0])
    np.testing.assert_array_equal(paths["posterior mean"][:, -1], eps.goal)


def test_the_turns_after_frame_k_are_drawn_and_those_before_kept():
    cfg = simulator.SimConfig(num_people=4, num_frames=9000, facilitator_type="teacher")
    ses = bc.Session.replay(cfg, 2)
    d = ses.draws
    t_k = np.array([40.0, 150.0, 251.3])
    at, spk = bc._turns_after(ses, t_k, np.random.default_rng(0), 64)
    for i, t in enumerate(t_k):
        past = d.turn_starts <= t
        real = at[i] > -bc.NEVER / 2
        known = real & (at[i] <= t)
        np.testing.assert_array_equal(at[i][known].reshape(64, -1)[0],
                                      d.turn_starts[past][-known[0].sum():])
        np.testing.assert_array_equal(spk[i][known].reshape(64, -1)[0],
                                      d.speakers[past][-known[0].sum():])
        drawn = at[i][:, bc.PAST_TURNS:]
        assert np.all(drawn > t) and np.all(np.diff(drawn, axis=-1) > 0)
        assert np.std(drawn[:, 0]) > 0.1                  # the current turn's end is drawn


def test_the_causal_posterior_lies_between_the_ramp_and_the_privileged_one():
    cfg = simulator.SimConfig(num_people=6, num_frames=9000, facilitator_type="music_teacher")
    table, _ = simulator.simulate_session(cfg, seed=4)
    eps, _ = make_episodes(table, stride=10)
    eps = eps.take(np.arange(0, len(eps), 25))
    rows = {r["row"]: r for r in bc.causal_session_rows(
        "s", "music_teacher", 0, bc.Session.replay(cfg, 4), eps, np.random.default_rng(1), 256)}
    for axis in ("r2_pitch", "r2_yaw"):
        causal = rows["causal posterior mean"][axis]
        # ≤ the privileged posterior in expectation; 32 episodes leave a few hundredths of noise
        assert rows["ramp"][axis] + 0.02 < causal < rows["posterior mean"][axis] + 0.05
    assert rows["causal posterior mean"]["usable_median"] > 50


def test_the_nearest_single_shift_is_the_one_the_mean_is():
    """A mean that is one shift at frame 12 (the simulator's duration) gives back that shift;
    a mean between two onsets gives the onset nearer in squared distance."""
    fac = np.zeros((2, 50, 2))
    fac[:, :, 0] = 0.6 * (np.arange(50) >= 30)                    # only the start and goal count
    eps = SimpleNamespace(fac=fac, goal=fac[:, -1], fps=30.0)
    dur = np.ceil((0.25 + 0.22 * 0.6) * 30)
    shift = lambda onset: 0.6 * simulator.min_jerk((np.arange(50) - onset) / dur)
    mean = np.zeros((2, 50, 2))
    mean[0, :, 0] = shift(12)
    mean[1, :, 0] = 0.7 * shift(20) + 0.3 * shift(30)
    got = bc.nearest_single_shift(mean, eps)
    np.testing.assert_allclose(got[0, :, 0], shift(12), atol=1e-12)
    errors = {o: np.sum((shift(o) - mean[1, :, 0]) ** 2) for o in range(50 - int(dur))}
    np.testing.assert_allclose(got[1, :, 0], shift(min(errors, key=errors.get)), atol=1e-12)
    assert np.all(got[..., 1] == 0.0)
