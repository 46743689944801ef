import numpy as np

from ibc_jax.tasks.gaze.metrics import asm, asm_reached, evaluate, r2, sparc, sparc_axes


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
