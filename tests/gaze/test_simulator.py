import numpy as np
import pytest

from data_prep.gaze.simulator import (
    CORPUS,
    SimConfig,
    look_at_angles,
    min_jerk,
    render,
    replay_facilitator,
    seat_azimuths,
    simulate_session,
)
from data_prep.gaze.stats import LITERATURE, session_statistics


@pytest.fixture(scope="module")
def sessions():
    # Short sessions (3.3 min each) so the test stays fast.
    return {ft: simulate_session(SimConfig(num_people=4, num_frames=6000, facilitator_type=ft),
                                 seed=11)
            for ft in ("teacher", "music_teacher", "musician")}


def test_statistics_in_literature_ranges(sessions):
    for ft, (table, truth) in sessions.items():
        stats = session_statistics(table, truth.speaker)
        for key, (lo, hi, _) in LITERATURE.items():
            assert lo <= stats[key] <= hi, (ft, key, stats[key])


def test_styles_differ_measurably(sessions):
    s = {ft: session_statistics(t, tr.speaker) for ft, (t, tr) in sessions.items()}
    # The teacher addresses participants most and with the shortest dwells; the musician looks
    # down at the instrument (lowest mean pitch) and dwells longest.
    assert (s["teacher"]["facilitator_looks_at_participants_speaking"]
            > s["musician"]["facilitator_looks_at_participants_speaking"] + 0.15)
    assert s["teacher"]["facilitator_dwell_median_s"] < s["musician"]["facilitator_dwell_median_s"]
    assert s["musician"]["facilitator_mean_pitch"] < s["teacher"]["facilitator_mean_pitch"] - 0.05


def test_seeded_and_shapes():
    cfg = SimConfig(num_people=6, num_frames=900, facilitator_type="musician")
    a, _ = simulate_session(cfg, seed=3)
    b, _ = simulate_session(cfg, seed=3)
    c, _ = simulate_session(cfg, seed=4)
    assert a.yaw.shape == (900, 6) and a.fps == 30.0
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(np.nan_to_num(a.yaw), np.nan_to_num(b.yaw))
    assert not np.array_equal(np.nan_to_num(a.yaw), np.nan_to_num(c.yaw))
    assert 0.9 < a.valid.mean() < 1.0  # some dropouts, not many


def test_min_jerk_profile_and_render():
    tau = np.linspace(0, 1, 101)
    x = min_jerk(tau)
    assert x[0] == 0 and x[-1] == 1 and np.all(np.diff(x) >= 0)
    np.testing.assert_allclose(np.max(np.gradient(x, tau)), 1.875, atol=1e-3)  # peak 1.875 A/T
    # One shift of 0.5 rad starting at 1 s with duration 0.25 + 0.2 * 0.5 = 0.35 s.
    traj = render(np.array([0.0, 1.0]), np.array([[0.0, 0.0], [0.5, 0.0]]), 100.0, 200, 0.25, 0.2)
    assert traj[99, 0] == 0 and traj[135, 0] == pytest.approx(0.5)
    assert traj[117, 0] == pytest.approx(0.5 * min_jerk(np.array(0.17 / 0.35)), abs=1e-9)


def test_geometry_and_corpus():
    ang = look_at_angles(seat_azimuths(4))
    np.testing.assert_allclose(np.rad2deg(np.abs(ang[0, 1:, 0])), [45, 0, 45], atol=1e-9)
    ang6 = look_at_angles(seat_azimuths(6))
    np.testing.assert_allclose(np.rad2deg(np.abs(ang6[0, 1:, 0])), [60, 30, 0, 30, 60], atol=1e-9)
    assert sum(p == 6 for _, p, _ in CORPUS) == 7 and sum(p == 4 for _, p, _ in CORPUS) == 9
    assert {ft for _, _, ft in CORPUS} == {"teacher", "music_teacher", "musician"}


@pytest.mark.parametrize("ft,people", [("teacher", 6), ("musician", 4)])
def test_the_facilitators_draws_replay_the_session(ft, people):
    """`replay_facilitator` draws what `simulate_session` drew: its segments and targets render
    the noiseless head exactly, and the recorded head less that and the sway is the estimator's
    noise (`noise_std`)."""
    cfg = SimConfig(num_people=people, num_frames=6000, facilitator_type=ft)
    table, truth = simulate_session(cfg, seed=5)
    d = replay_facilitator(cfg, 5)
    clean = render(d.segments, d.targets, cfg.fps, cfg.num_frames, cfg.shift_t0_s,
                   cfg.shift_k_s_per_rad)
    np.testing.assert_array_equal(clean, truth.clean[:, 0])
    t = np.arange(cfg.num_frames) / cfg.fps
    np.testing.assert_array_equal(d.target_ids[np.searchsorted(d.segments, t, side="right") - 1],
                                  truth.target[:, 0])
    v = table.valid[:, 0]
    rest = np.stack([table.yaw[v, 0], table.pitch[v, 0]], -1) - clean[v] - d.sway[v]
    np.testing.assert_allclose(rest.std(0), cfg.noise_std, rtol=0.1)
    assert np.all(np.abs(rest.mean(0)) < 3e-4)
