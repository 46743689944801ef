"""The paths and rows of `experiments.gaze.bayes_ceiling` (docs/gaze_study.md §D8)."""

from types import SimpleNamespace

import numpy as np
import pytest

from data_prep.gaze import sim_posterior as sp
from data_prep.gaze import simulator
from data_prep.gaze.windows import make_episodes
from experiments.gaze import bayes_ceiling as bc
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import evaluation


def test_the_posterior_mean_bounds_every_path_on_a_session():
    """On a short session's episodes the posterior mean scores above the most typical and the
    re-drawn human path and above the ramp; the drawn path shifts about as often as the human;
    the human's error is about the posterior's own variance; the typical path times its shifts."""
    cfg = simulator.SimConfig(num_people=6, num_frames=9000, facilitator_type="teacher")
    table, _ = simulator.simulate_session(cfg, seed=11)
    eps, _ = make_episodes(table, stride=10)
    eps = eps.take(np.arange(0, len(eps), 7))
    paths = bc.ceiling_paths(sp.Session.replay(cfg, 11), eps, np.random.default_rng(0), 256)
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
    # The posterior knows when: its typical path's half-way crossings miss the human's by far
    # fewer frames than a crossing on the human's median frame (the human's own miss by none).
    assert human["timing_mae_frames"] == 0 and human["timing_episodes"] > 20
    assert (r2["most typical human path"]["timing_mae_frames"]
            < 0.85 * r2["most typical human path"]["timing_constant_mae_frames"])
    assert r2["best single shift"]["asm"] == 1.0 and r2["best single shift"]["shifts_per_episode"] < 1.01
    np.testing.assert_array_equal(paths["posterior mean"][:, 0], eps.fac[:, 0])
    np.testing.assert_array_equal(paths["posterior mean"][:, -1], eps.goal)


def test_the_causal_posterior_lies_between_the_ramp_and_the_privileged_one():
    cfg = simulator.SimConfig(num_people=6, num_frames=9000, facilitator_type="music_teacher")
    table, _ = simulator.simulate_session(cfg, seed=4)
    eps, _ = make_episodes(table, stride=10)
    eps = eps.take(np.arange(0, len(eps), 25))
    rows = {r["row"]: r for r in bc.causal_session_rows(
        "s", "music_teacher", 0, sp.Session.replay(cfg, 4), eps, np.random.default_rng(1), 256)}
    for axis in ("r2_pitch", "r2_yaw"):
        causal = rows["causal posterior mean"][axis]
        # ≤ the privileged posterior in expectation; 32 episodes leave a few hundredths of noise
        assert rows["ramp"][axis] + 0.02 < causal < rows["posterior mean"][axis] + 0.05
        # Knowing less (only the speaker on frame 0, the turns before drawn) the open-loop mean
        # is no better than with the session's turns, and still above the ramp.
        known = rows["open-loop posterior mean"][f"{axis}_every_frame"]
        drawn = rows["open-loop posterior mean" + bc.OBSERVATION_ONLY][f"{axis}_every_frame"]
        assert rows["ramp"][f"{axis}_every_frame"] < drawn < known + 0.03
    assert rows["causal posterior mean"]["usable_median"] > 50
    # The human's row: its own figures, the reference of every human-likeness target.
    human, own = rows["human"], evaluation.score(eps.fac, eps)
    assert human["r2_pitch"] == pytest.approx(1) and human["dwell_w1_s_every_frame"] == 0
    for key in ("sparc_pitch", "shifts_per_episode", "dwell_median_s"):
        assert human[f"{key}_every_frame"] == pytest.approx(own[f"{key}_human"])
    for radius in bc.GATES:
        assert 0 <= rows[bc.gated(radius)]["share_given_the_mean"] <= 1
    assert "share_given_the_mean" not in rows["open-loop posterior mean"]
    # A hedge of the typical path toward the mean: squared error is convex in the path, so its
    # R² on every frame is at least the blend of the two R²s (pooled over the same frames).
    for alpha in bc.HEDGES:
        for axis in ("r2_pitch", "r2_yaw"):
            r2 = {k: rows[k][f"{axis}_every_frame"] for k in (
                "open-loop most typical human path", "open-loop posterior mean", bc.hedged(alpha))}
            assert r2[bc.hedged(alpha)] >= ((1 - alpha) * r2["open-loop most typical human path"]
                                            + alpha * r2["open-loop posterior mean"]) - 1e-9
    # The table: every row as wide as its header, the timing column filled where the paths
    # are scored on every frame, the constant crossing's line under it.
    text = bc.table(bc.averaged(list(rows.values())))
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    width = len(lines[0].split("|"))
    assert all(len(ln.split("|")) == width for ln in lines)
    ramp = next(ln for ln in lines if ln.startswith("| ramp |"))
    assert ramp.split("|")[-2].strip() == f"{rows['ramp']['timing_mae_frames_every_frame']:.1f}"
    assert "a crossing on the human's median frame misses by" in text


def test_hedged_and_gated_paths_are_made_of_the_typical_path_and_the_mean():
    cfg = simulator.SimConfig(num_people=4, num_frames=3000, facilitator_type="musician")
    table, _ = simulator.simulate_session(cfg, seed=2)
    eps, _ = make_episodes(table, stride=10)
    eps = eps.take(np.arange(0, len(eps), 60))
    paths = bc.open_loop_paths(sp.Session.replay(cfg, 2), eps, np.random.default_rng(3), 64)
    typical, mean = paths["open-loop most typical human path"], paths["open-loop posterior mean"]
    assert np.abs(typical - mean).max() > 1e-3          # the two differ, so the blend is tested
    for alpha in bc.HEDGES:
        got = paths[bc.hedged(alpha)]
        np.testing.assert_allclose(got, (1 - alpha) * typical + alpha * mean, atol=1e-12)
        np.testing.assert_array_equal(got[:, 0], eps.fac[:, 0])     # it starts where the head is
    assert len({bc.hedged(a) for a in bc.HEDGES}) == len(bc.HEDGES)
    for radius in bc.GATES:
        got, share = bc.gate(typical, mean, radius)
        np.testing.assert_array_equal(paths[bc.gated(radius)], got)
        assert paths[bc.gated(radius) + bc.SHARE] == share
    # With micro-motion: the row plus the estimator's noise (0.003 rad per frame and axis).
    for name in bc.MICRO_ROWS:
        noise = (paths[name + bc.MICRO] - paths[name])[:, 1:]
        assert abs(noise.std() - 0.003) < 0.0006 and abs(noise.mean()) < 0.0008
        np.testing.assert_array_equal(paths[name + bc.MICRO][:, 0], eps.fac[:, 0])


def test_the_gate_gives_the_mean_where_the_two_lie_apart():
    """Episodes whose paths differ by a constant c on every frame and axis lie c apart (RMS):
    those beyond the radius get the mean, the rest the typical path."""
    typical = np.zeros((4, 50, 2))
    offsets = np.array([0.0, 0.04, 0.06, 0.2])
    mean = typical + offsets[:, None, None]
    got, share = bc.gate(typical, mean, 0.05)
    np.testing.assert_array_equal(got[:2], typical[:2])
    np.testing.assert_array_equal(got[2:], mean[2:])
    assert share == 0.5
    assert bc.gate(typical, mean, 0.1)[1] == 0.25 and bc.gate(typical, mean, 1.0)[1] == 0.0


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


@pytest.mark.parametrize("samples,episodes,flag", [(1, 0, "num_samples"), (64, -1, "max_episodes"),
                                                   (True, 0, "num_samples")])
def test_bad_settings_are_refused_naming_the_flag(samples, episodes, flag):
    with pytest.raises(UserError, match=f"--{flag}"):
        bc.check_settings(samples, episodes)
    bc.check_settings(64, 0)
