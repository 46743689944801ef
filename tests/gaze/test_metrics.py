import numpy as np
import pytest

from ibc_jax.tasks.gaze.metrics import (
    asm,
    asm_reached,
    crossing_frame,
    evaluate,
    r2,
    sparc,
    sparc_axes,
    timing_error,
)


def test_asm_threshold_inclusive():
    goal = np.zeros((4, 2))
    final = np.array([[0.01, 0.0], [0.012, 0.016], [0.02, 0.001], [0.0, -0.019]])
    # distances: 0.01, 0.02 (3-4-5 triangle), 0.02002, 0.019
    assert asm(final, goal) == 0.75


def test_asm_reached_uses_the_closest_approach():
    goal = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    traj = np.zeros((3, 4, 2))
    traj[0, :, 0] = [0.0, 0.5, 0.985, 0.7]    # passes within 0.015 at frame 2, ends 0.3 away
    traj[1, :, 1] = [0.5, 0.3, 0.1, 0.021]    # never within 0.02
    traj[2, :, 0] = [0.02, 0.3, 0.3, 0.3]     # within (inclusive) at the first frame only
    assert asm_reached(traj, goal) == 2 / 3
    assert asm(traj[:, -1], goal) == 0.0      # no episode ends within the threshold
    out = evaluate(traj, traj, goal, fs=30.0)
    assert out["asm_reached"] == 2 / 3 and out["asm"] == 0.0


def test_r2_against_independent_formula():
    rng = np.random.default_rng(0)
    true = np.cumsum(rng.normal(size=(5, 50)), axis=1)
    pred = true + rng.normal(scale=0.5, size=true.shape)
    pred[:, 0] = true[:, 0]
    d = (true - true[:, :1]).ravel()
    e = (pred - true).ravel()
    expected = 1 - np.mean(e ** 2) / np.var(d)
    assert abs(r2(pred, true) - expected) < 1e-12
    assert r2(true, true) == 1.0
    still = np.repeat(true[:, :1], 50, axis=1)  # not moving at all
    assert r2(still, true) < 0.0


def test_sparc_reference_value():
    t = np.arange(-1, 1, 0.01)
    assert abs(sparc(np.exp(-5 * t ** 2), 100) - (-1.41403)) < 1e-5


def test_sparc_less_smooth_and_zero_profile():
    t = np.arange(-1, 1, 0.01)
    one = sparc(np.exp(-5 * t ** 2), 100)
    two = sparc(np.exp(-40 * (t - 0.4) ** 2) + np.exp(-40 * (t + 0.4) ** 2), 100)
    assert two < one
    assert np.isnan(sparc(np.zeros(50), 30))
    traj = np.zeros((2, 50, 2))
    traj[1, :, 0] = np.linspace(0, 1, 50) ** 2
    yaw, pitch, undefined = sparc_axes(traj, 30.0)
    assert np.isnan(yaw[0]) and np.isfinite(yaw[1]) and np.isnan(pitch).all() and undefined == 3


def test_evaluate_perfect_prediction():
    rng = np.random.default_rng(1)
    true = np.cumsum(rng.normal(scale=0.01, size=(3, 50, 2)), axis=1)
    out = evaluate(true, true, true[:, -1], 30.0)
    assert out["asm"] == 1.0 and out["r2_yaw"] == 1.0 and out["r2_pitch"] == 1.0
    assert out["sparc_yaw"] == out["sparc_yaw_human"]


def _hand_trajectories():
    """Two tiny trajectories at 10 fps (yaw, pitch in rad), built step by step."""
    steps_a = [(0, 0)] * 3 + [(0.2, 0.0), (0.1, 0.0)] + [(0.01, 0)] * 4 + [(0, -0.3)] + [(0, 0)] * 2
    steps_b = [(0, 0)] * 6 + [(-0.5, 0.1)] + [(0, 0)] * 5
    start = np.array([0.1, -0.1])
    return np.stack([start + np.concatenate([[[0.0, 0.0]], np.cumsum(np.array(s, float), 0)])
                     for s in (steps_a, steps_b)])


def test_segmentation_and_wasserstein_against_hand_computation():
    import scipy.stats

    from ibc_jax.tasks.gaze.metrics import human_likeness, segment, segments, wasserstein1

    traj = _hand_trajectories()                     # [2, 13, 2]
    # Episode 0: 3 still steps, a shift of 2 steps (0.2 + 0.1 rad: 2 and 1 rad/s), 4 steps of
    # 0.01 rad (0.1 rad/s, below 0.5 rad/s: fixation), a 1-step shift of 0.3 rad, 2 still.
    dwell, amp = segment(traj[0], 10.0)
    np.testing.assert_allclose(dwell, [0.3, 0.4, 0.2])
    np.testing.assert_allclose(amp, [0.3, 0.3])
    dwell_b, amp_b = segment(traj[1], 10.0)
    np.testing.assert_allclose(dwell_b, [0.6, 0.5])
    np.testing.assert_allclose(amp_b, [np.hypot(0.5, 0.1)])
    d, a, rate = segments(traj, 10.0)
    assert rate == 1.5 and len(d) == 5
    # Wasserstein-1 against scipy's, on the hand lists and on random samples.
    assert wasserstein1(dwell, dwell_b) == pytest.approx(
        scipy.stats.wasserstein_distance(dwell, dwell_b))
    rng = np.random.default_rng(1)
    x, y = rng.lognormal(size=37), rng.lognormal(0.3, size=11)
    assert wasserstein1(x, y) == pytest.approx(scipy.stats.wasserstein_distance(x, y))
    assert np.isnan(wasserstein1([], y))
    # A still policy against episode 0: one 1.2 s fixation, no shift.
    still = np.repeat(traj[:1, :1], 13, axis=1)
    h = human_likeness(still, traj[:1], 10.0)
    assert h["dwell_w1_s"] == pytest.approx(scipy.stats.wasserstein_distance([1.2], dwell))
    assert np.isnan(h["shift_amp_w1_rad"]) and h["shifts_per_episode"] == 0
    assert h["shifts_per_episode_human"] == 2


def test_speaker_gaze_fraction_by_hand():
    from ibc_jax.tasks.gaze.metrics import looked_at, speaker_gaze_fraction

    still = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]])           # 3 participants
    faces = np.broadcast_to(still, (1, 5, 3, 2))                       # [E, K, P, 2]
    mask = np.array([[1, 1, 0]])                                       # the third is absent
    traj = np.array([[[0.5, 0.0], [0.45, 0.1], [-0.2, 0.0], [0.0, 0.0], [-0.5, 0.05]]])
    present = np.broadcast_to(mask[:, None] > 0, (1, 5, 3))
    np.testing.assert_array_equal(looked_at(traj, faces, present), [[0, 0, -1, -1, 1]])
    # Within 0.25 rad (LOOK_TOLERANCE) of a face: (0.45, 0.1) is 0.11 from face 0; NaN: none.
    assert looked_at(np.array([0.5, 0.24]), still, [True] * 3) == 0
    assert looked_at(np.array([0.5, 0.26]), still, [True] * 3) == -1
    assert looked_at(np.array([np.nan, 0.0]), still, [True] * 3) == -1
    speaking = np.zeros((1, 5, 3))
    speaking[0, 0:3, 0] = 1        # frames 0-2: participant 0 talks
    speaking[0, 4, 0] = 1          # frame 4: participant 0 talks, the facilitator looks at 1
    # frame 3: nobody among the participants (the facilitator talks): not counted.
    assert speaker_gaze_fraction(traj, faces, mask, speaking) == pytest.approx(2 / 4)
    speaking[0, 4, 1] = 1          # overlap: 0 and 1 both talk at frame 4 → a hit
    assert speaker_gaze_fraction(traj, faces, mask, speaking) == pytest.approx(3 / 4)
    assert np.isnan(speaker_gaze_fraction(traj, faces, mask, np.zeros((1, 5, 3))))
    # Faces that move: participant 1 walks onto the gaze of frame 2 (−0.2, 0): a hit there.
    moving = faces.copy()
    moving[0, 2, 1] = [-0.2, 0.0]
    speaking[0, 2, 1] = 1
    speaking[0, 2, 0] = 0
    assert looked_at(traj, moving, present)[0, 2] == 1
    assert speaker_gaze_fraction(traj, moving, mask, speaking) == pytest.approx(4 / 4)


def test_sparc_joined_is_the_whole_profile():
    from ibc_jax.tasks.gaze.metrics import sparc_joined

    rng = np.random.default_rng(2)
    traj = np.cumsum(rng.normal(scale=0.01, size=(3, 50, 2)), axis=1)
    yaw, pitch = sparc_joined(traj, 30.0)
    speed = np.abs(np.diff(traj, axis=1)) * 30.0
    assert yaw == sparc(np.concatenate(list(speed[..., 0])), 30.0)
    assert pitch == sparc(np.concatenate(list(speed[..., 1])), 30.0)
    # Longer joined profiles reach far more negative values than per-episode SPARC.
    per = np.mean(sparc_axes(traj, 30.0)[0])
    assert yaw < per - 2


def test_weighted_r2_is_r2_with_frames_repeated():
    """Weights of ones give the plain R²; an integer weight counts a frame that many times."""
    rng = np.random.default_rng(0)
    true = np.cumsum(rng.normal(size=(6, 5)), 1)
    pred = true + 0.3 * rng.normal(size=true.shape)
    assert r2(pred, true, np.ones(5)) == pytest.approx(r2(pred, true))
    w = np.array([1, 3, 1, 2, 1])
    rep = np.repeat(np.arange(5), w)
    assert r2(pred, true, w) == pytest.approx(r2(pred[:, rep], true[:, rep]))


def test_crossing_frame_on_a_ramp_a_step_and_a_path_that_never_arrives():
    k = np.arange(50)
    traj = np.zeros((4, 50, 2))
    goal = np.array([[0.49, 0.0], [0.0, -0.3], [0.4, 0.3], [0.0, 0.0]])
    traj[0, :, 0] = 0.01 * k                       # a ramp: half of 0.49 rad after 24.5 frames
    traj[1, 10:, 1] = -0.3                         # a step on frame 10
    traj[2, :, :] = 0.2 * np.array([0.4, 0.3])     # holds 0.2 of the way from frame 0 on
    traj[2, 0] = 0.0
    # The fourth episode's goal is its start: nothing to cross.
    assert crossing_frame(traj, goal).tolist() == [25, 10, 50, 50]
    assert crossing_frame(traj, goal, fraction=0.1).tolist() == [5, 10, 1, 50]
    # Sideways motion does not count: only the projection on start → goal.
    side = np.zeros((1, 50, 2))
    side[0, 5:, 1] = 1.0
    assert crossing_frame(side, np.array([[1.0, 0.0]])).tolist() == [50]


def test_timing_error_against_hand_counted_crossings():
    rng = np.random.default_rng(0)
    e, k = 40, 50
    onset = rng.integers(5, 40, e)
    goal = np.column_stack([rng.uniform(0.2, 0.8, e), np.zeros(e)])
    goal[-5:] = 0.05                                # too small a shift: not scored
    true = np.zeros((e, k, 2))
    pred = np.zeros((e, k, 2))
    late = onset + 3
    for i in range(e):
        true[i, onset[i]:] = goal[i]
        pred[i, late[i]:] = goal[i]
    pred[:, 0] += 0.01                              # a policy's own frame 0 is not its start
    out = timing_error(pred, true, goal)
    kept = onset[:-5]
    assert out["episodes"] == e - 5
    assert out["mae_frames"] == pytest.approx(3.0) and out["bias_frames"] == pytest.approx(3.0)
    assert out["constant_mae_frames"] == pytest.approx(np.mean(np.abs(kept - np.median(kept))))
    assert out["correlation"] == pytest.approx(1.0)
    none = timing_error(pred, true, goal, min_amplitude=10.0)
    assert none["episodes"] == 0 and np.isnan(none["mae_frames"])
