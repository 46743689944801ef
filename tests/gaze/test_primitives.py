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
