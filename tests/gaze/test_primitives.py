"""Minimum-jerk shifts and their timing (`ibc_jax.tasks.gaze.primitives`)."""

import jax.numpy as jnp
import numpy as np

from data_prep.gaze.simulator import SimConfig, simulate_session
from ibc_jax.tasks.gaze import primitives as pr


def test_min_jerk_profile_by_hand():
    tau = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(pr.min_jerk(tau), [0.0, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(pr.min_jerk(jnp.asarray(tau), jnp), pr.min_jerk(tau), atol=1e-7)
    # Zero speed and acceleration at both ends; peak speed 1.875 in the middle.
    t = np.linspace(0, 1, 10001)
    v = np.gradient(pr.min_jerk(t), t)
    assert abs(v.max() - 1.875) < 1e-3 and v[0] < 1e-3 and v[-1] < 1e-3


def test_shift_position_goes_from_start_to_target_in_its_duration():
    start, target = np.array([0.2, -0.1]), np.array([-0.4, 0.1])
    k = np.arange(30)
    x = pr.shift_position(start, target, onset=10.0, duration=12.0, k=k[:, None].squeeze(-1))
    np.testing.assert_allclose(x[:11], np.broadcast_to(start, (11, 2)))
    np.testing.assert_allclose(x[22:], np.broadcast_to(target, (8, 2)))
    np.testing.assert_allclose(x[16], (start + target) / 2)
    assert pr.ShiftTiming().frames(np.array([0.0, 1.0]), 30.0).tolist() == [7.5, 14.1]


def test_fitted_timing_recovers_the_simulators():
    """The simulator renders T = 0.25 s + 0.22 s/rad · A: fitted on its clean trajectories
    (no sway, no noise) the timing comes back within a frame or two over 20–90° shifts."""
    table, truth = simulate_session(SimConfig(num_people=4, num_frames=9000), seed=3)
    clean = truth.clean[:, 0]                                     # the facilitator, [T, 2]
    timing = pr.fit_shift_timing(clean[None], 30.0)
    for amp in (0.35, 0.8, 1.5):
        got, want = timing.frames(amp, 30.0), pr.ShiftTiming().frames(amp, 30.0)
        assert abs(got - want) < 2.0, (amp, got, want)
    on, off = pr.shift_extents(clean, 30.0)
    assert len(on) > 20 and np.all(off > on)


def test_continuation_boundary_conditions_by_finite_differences():
    """c(τ) adds a start velocity: c(0) = c(1) = 0, c'(0) = 1, c'(1) = c''(0) = c''(1) = 0."""
    h = 1e-4
    c = lambda t: pr.continuation(np.asarray(t, float))
    assert abs(float(c(0.0))) < 1e-12 and abs(float(c(1.0))) < 1e-12
    assert abs((c(h) - c(0.0)) / h - 1.0) < 1e-3 and abs((c(1.0) - c(1 - h)) / h) < 1e-3
    assert abs((c(2 * h) - 2 * c(h) + c(0.0)) / h ** 2) < 1e-2
    assert abs((c(1.0) - 2 * c(1 - h) + c(1 - 2 * h)) / h ** 2) < 1e-2
    np.testing.assert_allclose(pr.continuation(jnp.linspace(-1, 2, 7), jnp),
                               c(np.linspace(-1, 2, 7)), atol=1e-6)


def test_a_continued_shift_starts_with_its_velocity_and_lands_at_rest():
    """From (0, 0) moving at 0.08 rad/frame towards (0.6, 0.1): the first frame moves by the
    start velocity, the shift ends on the target at rest and never turns back (v0·T ≤ 2.5 Δ)."""
    start, target, v0 = np.zeros(2), np.array([0.6, 0.1]), np.array([0.08, 0.0])
    full = float(np.ceil(pr.ShiftTiming().frames(np.linalg.norm(target), 30.0)))
    dur = float(pr.continuation_frames(start, target, v0, full))
    # 1.875 · R / v∥ = 1.875 · 0.608 / 0.0789 = 14.4 → 15 frames, the shift's own 14 the cap.
    assert dur == min(np.ceil(1.875 * np.linalg.norm(target) / (v0 @ target /
                                                                 np.linalg.norm(target))), full)
    k = np.arange(0, 40, dtype=float)
    x = pr.shift_position(start, target, 0.0, dur, k, start_velocity=v0)
    np.testing.assert_allclose(x[1] - x[0], v0, atol=0.01)          # moving on at once
    from_rest = pr.shift_position(start, target, 0.0, dur, k)
    assert np.linalg.norm(from_rest[1] - from_rest[0]) < 0.01
    np.testing.assert_allclose(x[int(dur):], np.broadcast_to(target, (40 - int(dur), 2)),
                               atol=1e-12)
    along = (x - start) @ (target - start)
    assert np.all(np.diff(along) >= -1e-12)                        # no turning back
    # Half-way through a 20-frame shift of 1 rad at its peak speed: 10 frames remain.
    peak = 1.875 / 20.0
    np.testing.assert_allclose(pr.continuation_frames(np.zeros(2), np.array([0.5, 0.0]),
                                                      np.array([peak, 0.0]), 30.0), 10.0)
    # A velocity away from the target: the shift's own duration, from rest.
    assert float(pr.continuation_frames(np.zeros(2), np.array([0.5, 0.0]),
                                        np.array([-peak, 0.0]), 13.0)) == 13.0
