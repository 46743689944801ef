"""The scripted reference policies (`ibc_jax.tasks.gaze.baselines`) on hand-made episodes, and
the evaluator's baseline rows."""

import numpy as np

from ibc_jax.tasks.gaze import baselines, metrics


def test_reference_policies_on_a_hand_made_episode():
    k = 50
    fac = np.zeros((2, k, 2))
    fac[0, :, 0] = np.linspace(0.0, 1.0, k)   # yaw ramps 0 -> 1 rad
    fac[1, 20:, 1] = -0.5                      # pitch steps to -0.5 at frame 20
    p = {name: f(fac) for name, f in baselines.BASELINES.items()}
    assert set(p) == {"hold", "jump", "ramp", "min_jerk", "midpoint_shift"}
    assert set(baselines.REPORTED) <= set(p)
    for traj in p.values():
        assert traj.shape == fac.shape
        np.testing.assert_allclose(traj[:, 0], fac[:, 0])  # every policy starts at the start
    for name in set(p) - {"hold"}:
        np.testing.assert_allclose(p[name][:, -1], fac[:, -1])  # and all but hold end at the goal
    np.testing.assert_allclose(p["hold"], np.repeat(fac[:, :1], k, 1))
    np.testing.assert_allclose(p["jump"][:, 1:], np.repeat(fac[:, -1:], k - 1, 1))
    # The ramp is episode 0's own trajectory: R² 1 on yaw.
    np.testing.assert_allclose(p["ramp"][0], fac[0], atol=1e-12)
    assert metrics.r2(p["ramp"][:1, :, 0], fac[:1, :, 0]) > 0.999
    one = p["midpoint_shift"][1, :, 1]
    assert np.all(one[:25] == 0.0) and np.all(one[25:] == -0.5)   # frame 24 is t = 0.49
    mj = p["min_jerk"][0, :, 0]
    assert abs(mj[k // 2] - 0.5) < 0.03 and np.all(np.diff(mj) >= 0)
    # Minimum jerk: zero speed at both ends, peak 1.875 A / T in the middle.
    speed = np.diff(mj) * (k - 1)
    assert speed[0] < 0.01 and speed[-1] < 0.01 and abs(speed.max() - 1.875) < 0.02
