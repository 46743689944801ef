import numpy as np

from data_prep.gaze.episodes import fill_gaps, make_episodes
from ibc_jax.tasks.gaze.episodes import FRAME_OBS_DIM, episode_observations, training_pairs
from tests.gaze.conftest import small_table


def test_features_and_actions_by_hand():
    t = small_table(t=8, p=4)  # yaw = 0.01 t + 0.1 i, pitch = -0.02 t + 0.05 i
    eps, counts = make_episodes(t, stride=2, length=4)
    assert counts["candidates"] == 3 and counts["kept"] == 3
    assert eps.start.tolist() == [0, 2, 4]
    obs = episode_observations(eps)
    assert obs.shape == (3, 4, FRAME_OBS_DIM)
    o = obs[1, 0]  # episode starting at frame 2, its first frame
    np.testing.assert_allclose(o[0:2], [0.02, -0.04])                    # facilitator gaze
    np.testing.assert_allclose(o[2:4], [0.01 * 30, -0.02 * 30])          # velocity
    np.testing.assert_allclose(o[4:6], [0.05, -0.10])                    # goal = frame 5
    np.testing.assert_allclose(o[6:12], [0.12, 0.01, 0.22, 0.06, 0.32, 0.11])  # participants
    np.testing.assert_allclose(o[12:16], [0, 0, 0, 0])                   # padding (4 people)
    np.testing.assert_allclose(o[16:21], [1, 1, 1, 0, 0])                # mask
    np.testing.assert_allclose(eps.actions, np.tile([0.01, -0.02], (3, 3, 1)), atol=1e-12)


def test_first_frame_velocity_is_zero():
    eps, _ = make_episodes(small_table(t=8), stride=2, length=4)
    np.testing.assert_allclose(eps.vel[0, 0], [0.0, 0.0])
    np.testing.assert_allclose(eps.vel[0, 1], [0.3, -0.6])


def test_training_pairs_history_tiled():
    eps, _ = make_episodes(small_table(t=8), stride=4, length=4)
    pairs = training_pairs(eps)
    obs = episode_observations(eps)
    assert pairs["observation"].shape == (2 * 3, 2 * FRAME_OBS_DIM)
    first = pairs["observation"][0]
    np.testing.assert_allclose(first, np.concatenate([obs[0, 0], obs[0, 0]]), atol=1e-6)
    np.testing.assert_allclose(pairs["observation"][1], np.concatenate([obs[0, 0], obs[0, 1]]),
                               atol=1e-6)
    np.testing.assert_allclose(pairs["action"][1], [0.01, -0.02], atol=1e-6)


def test_fill_gaps():
    v = np.arange(12.0)
    valid = np.ones(12, bool)
    valid[[2, 3]] = False        # short gap: interpolated
    valid[6:10] = False          # long gap (4 > max_gap 3): kept invalid
    valid[0] = False             # edge gap: kept invalid
    filled, usable = fill_gaps(np.where(valid, v, np.nan), valid, max_gap=3)
    np.testing.assert_allclose(filled[[2, 3]], [2.0, 3.0])
    assert usable.tolist() == [False, True, True, True, True, True, False, False, False, False,
                               True, True]


def test_gap_handling_drops_and_counts():
    t = small_table(t=20, p=4)
    t.valid[5, 2] = False                 # short: interpolated
    t.valid[12:19, 1] = False             # long: episodes touching it dropped
    t.yaw[~t.valid] = np.nan
    t.pitch[~t.valid] = np.nan
    eps, counts = make_episodes(t, stride=1, length=4, max_gap=5)
    assert counts["interpolated_frames"] == 1 and counts["long_gap_frames"] == 7
    # Episodes may not touch frames 12..18, nor start at 19 (velocity needs frame 18).
    assert eps.start.tolist() == list(range(0, 9))
    assert counts["dropped"] == counts["candidates"] - 9
    np.testing.assert_allclose(eps.participants[5, 0, 1], [0.01 * 5 + 0.2, -0.1 + 0.1], atol=1e-12)
