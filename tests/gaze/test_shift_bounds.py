"""The oracle plan executions of `experiments.gaze.shift_bounds` (docs/gaze_study.md §D1, §D4)."""

from types import SimpleNamespace

import numpy as np

from experiments.gaze.shift_bounds import execute_plans, fit_fraction, progress
from ibc_jax.tasks.gaze import primitives, shifts

FPS = 30.0
NINE = primitives.ShiftTiming(t0_s=0.3, k_s_per_rad=0.0)   # every shift 9 frames


def episode(shift_list, before=0):
    """One `[1, 50, 2]` episode of 9-frame minimum-jerk shifts `(onset, (dyaw, dpitch))` from
    (0, 0), the first `before` frames earlier than frame 0; its velocity and goal."""
    k = np.arange(-1, 50, dtype=float) + before
    x = np.zeros((51, 2))
    for onset, delta in shift_list:
        x += np.asarray(delta) * primitives.min_jerk((k - onset) / 9.0)[:, None]
    fac = x[1:][None]
    vel = (np.diff(x, axis=0) * FPS)[None]
    return SimpleNamespace(fac=fac, vel=vel, goal=fac[:, -1])


def test_the_human_plan_from_rest_is_the_human():
    eps = episode([(10, (0.5, 0.0)), (30, (0.0, -0.45))])
    traj = execute_plans(eps, shifts.plans(eps.fac, FPS), NINE, sigma=0.0)
    np.testing.assert_allclose(traj, eps.fac, atol=1e-9)


def test_a_shift_cut_by_the_episode_end_is_passed_in_flight():
    """A 0.6 rad shift from frame 44 is still under way on frame 49: from rest the policy
    starts it at its deadline (40) and lands at rest; ending in flight it follows the human."""
    eps = episode([(44, (0.6, 0.0))])
    plans = shifts.plans(eps.fac, FPS)
    rest = execute_plans(eps, plans, NINE, sigma=0.0)
    fly = execute_plans(eps, plans, NINE, continue_start=True, end_in_flight=True, sigma=0.0)
    for traj in (rest, fly):
        np.testing.assert_allclose(traj[0, -1], eps.goal[0], atol=1e-9)
    assert np.abs(fly - eps.fac).max() < 0.25 * np.abs(rest - eps.fac).max()
    speed = lambda x: np.linalg.norm(x[0, -1] - x[0, -2]) * FPS
    assert speed(rest) < 0.2 and speed(fly) > 0.5 * speed(eps.fac)


def test_a_shift_under_way_at_the_start_is_continued():
    """The episode begins 4 frames into a 0.8 rad shift: continued with its velocity the
    execution stays near the human's; from rest it lags behind."""
    eps = episode([(0, (0.8, 0.0))], before=4)
    plans = shifts.plans(eps.fac, FPS)
    assert plans[0, 0] == 0
    rest = execute_plans(eps, plans, NINE, sigma=0.0)
    cont = execute_plans(eps, plans, NINE, continue_start=True, sigma=0.0)
    np.testing.assert_allclose(cont[0, -1], eps.goal[0], atol=1e-9)
    err = lambda x: np.abs(x - eps.fac).max()
    assert err(cont) < 0.5 * err(rest)
    np.testing.assert_allclose(cont[0, 1] - cont[0, 0], eps.vel[0, 0] / FPS, atol=0.02)


def test_progress_is_the_covered_fraction_of_the_start_to_goal_displacement():
    eps = episode([(10, (0.5, 0.0)), (30, (0.0, -0.45))])
    frac, d2 = progress(eps)
    np.testing.assert_allclose(d2, [0.5 ** 2 + 0.45 ** 2])
    np.testing.assert_allclose(frac[0, [0, 49]], [0.0, 1.0], atol=1e-12)
    # After the first shift the head is at (0.5, 0): its projection on the way to the goal.
    np.testing.assert_allclose(frac[0, 25], 0.25 / (0.25 + 0.2025), rtol=1e-9)


def test_the_weighted_ridge_fit_recovers_a_linear_relation():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((500, 3))
    frac = x @ np.array([0.5, -0.2, 0.1]) + 0.3
    w, b = fit_fraction(x, frac, rng.uniform(0.1, 2.0, 500), l2=1e-9)
    np.testing.assert_allclose(w, [0.5, -0.2, 0.1], atol=1e-6)
    np.testing.assert_allclose(b, 0.3, atol=1e-6)
    # A heavier weight pulls the fit towards its rows.
    y = np.where(np.arange(500) < 250, 1.0, 0.0)
    one = np.ones((500, 0))
    assert fit_fraction(one, y, np.where(np.arange(500) < 250, 3.0, 1.0))[1] > 0.7
