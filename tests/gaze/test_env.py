import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_prep.episodes import make_episodes, training_pairs
from data_prep.simulator import SimConfig, simulate_session
from ibc_jax import metrics
from ibc_jax.envs.gaze import (
    EpisodeData,
    GazeGymEnv,
    GazeParams,
    make_replay,
    make_rollout,
    pd_frame,
    reset,
    step,
)


@pytest.fixture(scope="module")
def episodes():
    table, _ = simulate_session(SimConfig(num_people=6, num_frames=1500), seed=5)
    eps, _ = make_episodes(table, stride=20)
    return eps


def test_pd_tracks_ground_truth(episodes):
    params = GazeParams.from_actions(episodes.actions)
    pos = np.asarray(make_replay()(params, EpisodeData.from_episodes(episodes),
                                   jnp.asarray(episodes.actions, jnp.float32)))
    out = metrics.evaluate(pos, episodes.fac, episodes.goal, 30.0)
    assert out["r2_yaw"] > 0.9999 and out["r2_pitch"] > 0.9999
    assert out["asm"] == 1.0
    assert np.abs(pos - episodes.fac).max() < 0.01


def test_pd_settles_within_a_frame():
    params = GazeParams(action_low=-jnp.ones(2), action_high=jnp.ones(2))
    pos, vel = pd_frame(params, jnp.zeros(2), jnp.zeros(2), jnp.array([0.1, -0.05]))
    # Critically damped, omega = 300 rad/s, 1/30 s: residual (1 + 10) e^-10 of the step.
    np.testing.assert_allclose(pos, [0.1, -0.05], rtol=2e-3)


def test_action_is_clipped(episodes):
    params = GazeParams(action_low=jnp.array([-0.01, -0.01]), action_high=jnp.array([0.01, 0.01]))
    data = jax.tree_util.tree_map(lambda x: x[0], EpisodeData.from_episodes(episodes))
    _, s0 = reset(params, data)
    _, s1, _, _ = step(params, s0, jnp.array([1.0, -1.0]), data)
    np.testing.assert_allclose(s1.pos - s0.pos, [0.01, -0.01], rtol=2e-3)


def test_scan_rollout_matches_gym_loop(episodes):
    params = GazeParams.from_actions(training_pairs(episodes)["action"])

    def policy(_, obs, key):  # toward the goal, reacting to a participant and the velocity
        del key
        cur, vel, goal = obs[..., 21:23], obs[..., 23:25], obs[..., 25:27]
        return 0.2 * (goal - cur) + 1e-3 * jnp.sin(50 * obs[..., 27:29]) + 1e-3 * vel

    data = EpisodeData.from_episodes(episodes.take(np.arange(3)))
    key = jax.random.key(0)
    pos, actions = make_rollout(policy)(None, params, data, key)
    env = GazeGymEnv(episodes.take(np.arange(3)), params)
    for e in range(3):
        obs, _ = env.reset(options={"episode": e})
        traj = [env._state.pos]
        for k in range(49):
            a = np.asarray(actions[e, k])
            # The same action the scan's policy computed from the same observation.
            expect = policy(None, jnp.asarray(obs)[None],
                            jax.random.fold_in(key, k))[0]
            np.testing.assert_allclose(a, expect, atol=1e-6)
            obs, _, done, _, info = env.step(a)
            traj.append(info["pos"])
        assert done
        np.testing.assert_allclose(np.stack(traj), pos[e], atol=1e-6)


@pytest.mark.parametrize("time_feature", [False, True])
def test_env_observations_match_training_data(episodes, time_feature):
    """Fed the recorded actions, the env shows the policy what the training pairs contain."""
    ep = episodes.take(np.arange(1))
    pairs = training_pairs(ep, time_feature)
    params = GazeParams.from_actions(ep.actions, time_feature=time_feature)
    env = GazeGymEnv(ep, params)
    obs, _ = env.reset(options={"episode": 0})
    seen = [obs]
    for k in range(48):
        obs, *_ = env.step(ep.actions[0, k])
        seen.append(obs)
    seen = np.stack(seen)
    assert seen.shape == pairs["observation"].shape
    d = 22 if time_feature else 21
    vel = np.r_[2:4, d + 2:d + 4]
    other = np.setdiff1d(np.arange(2 * d), vel)
    if time_feature:
        np.testing.assert_allclose(seen[[0, 1, 48], 2 * d - 1], [1.0, 48 / 49, 1 / 49], atol=1e-6)
    np.testing.assert_allclose(seen[:, other], pairs["observation"][:, other], atol=2e-3)
    np.testing.assert_allclose(seen[:, vel], pairs["observation"][:, vel], atol=0.1)
