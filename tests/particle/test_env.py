"""The functional particle environment and oracles against hand computations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax import rollout
from ibc_jax.tasks.particle import env as particle

KEY = jax.random.key(0)  # step keys: the particle env is deterministic and ignores them


def oracle_rollouts(num_episodes, params, multimodal=False):
    run = rollout.make_rollout(particle.ENV, lambda _: particle.oracle_policy(multimodal))
    episode, final = run(None, params, rollout.seed_keys(0, num_episodes))
    return episode, particle.episode_metrics(final, params)


def hand_step(pos, vel, action, k_p=10.0, k_v=5.0, dt=0.005, repeats=10):
    pos, vel = np.array(pos, np.float64), np.array(vel, np.float64)
    for _ in range(repeats):
        u = k_p * (action - pos) - k_v * vel
        pos, vel = pos + vel * dt, vel + u * dt
    return pos, vel


@pytest.mark.parametrize("dim", [1, 3])
def test_step_matches_hand_pd_update(dim):
    params = particle.EnvParams(dim=dim)
    obs, state = particle.reset(jax.random.key(3), params)
    rng = np.random.default_rng(0)
    pos, vel = np.asarray(state.pos, np.float64), np.zeros(dim)
    step = jax.jit(particle.step, static_argnums=3)
    for t in range(params.n_steps):
        action = rng.uniform(0, 1, dim).astype(np.float32)
        obs, state, reward, done, _ = step(KEY, state, action, params)
        pos, vel = hand_step(pos, vel, action)
        np.testing.assert_allclose(obs["pos_agent"], pos, atol=1e-5)
        np.testing.assert_allclose(obs["vel_agent"], vel, atol=1e-5)
        assert bool(done) == (t == params.n_steps - 1)
    assert int(state.t) == 50


def test_reset_ranges_and_metrics_by_hand():
    params = particle.EnvParams(dim=2)
    keys = jax.random.split(jax.random.key(0), 256)
    obs, state = jax.vmap(lambda k: particle.reset(k, params))(keys)
    for k in ("pos_agent", "pos_first_goal", "pos_second_goal"):
        assert obs[k].shape == (256, 2) and 0 <= float(obs[k].min()) and float(obs[k].max()) <= 1
        assert float(obs[k].std()) > 0.2  # uniform in [0, 1]: std 0.29
    assert float(jnp.abs(obs["vel_agent"]).max()) == 0.0
    # Drive one episode with a fixed setpoint and recompute the metrics by hand.
    _, s = particle.reset(jax.random.key(1), params)
    target = np.asarray(s.second_goal)
    pos, vel = np.asarray(s.pos, np.float64), np.zeros(2)
    g1, g2 = np.asarray(s.first_goal), np.asarray(s.second_goal)
    d1 = [np.linalg.norm(pos - g1)]
    d2 = [np.linalg.norm(pos - g2)]
    for _ in range(params.n_steps):
        _, s, _, _, _ = particle.step(KEY, s, target, params)
        pos, vel = hand_step(pos, vel, target)
        d1.append(np.linalg.norm(pos - g1))
        d2.append(np.linalg.norm(pos - g2))
    m = particle.metrics(s, params)
    np.testing.assert_allclose(m["avg_dist_first_goal"], min(d1), atol=1e-5)
    np.testing.assert_allclose(m["avg_dist_second_goal"], min(d2), atol=1e-5)
    np.testing.assert_allclose(m["avg_final_dist_second_goal"], d2[-1], atol=1e-5)
    expected = min(d1) < 0.05 and min(d2) < 0.05 and d2[-1] < 0.05
    assert bool(m["success"]) == expected


def test_actions_are_clipped_to_unit_box():
    params = particle.EnvParams(dim=2)
    _, s = particle.reset(jax.random.key(2), params)
    a = particle.step(KEY, s, jnp.array([3.0, -2.0]), params)[1]
    b = particle.step(KEY, s, jnp.array([1.0, 0.0]), params)[1]
    np.testing.assert_array_equal(a.pos, b.pos)


def test_flatten_order():
    obs = {k: np.full(2, i, np.float32) for i, k in enumerate(particle.OBS_KEYS)}
    np.testing.assert_array_equal(particle.flatten_obs(obs), [0, 0, 1, 1, 2, 2, 3, 3])
    with pytest.raises(KeyError, match="vel_agent"):
        particle.flatten_obs({k: obs[k] for k in particle.OBS_KEYS[:3]})


@pytest.mark.parametrize("dim", [2, 8])
def test_oracle_succeeds(dim):
    params = particle.EnvParams(dim=dim)
    episode, m = oracle_rollouts(200, params)
    assert float(m["success"].mean()) >= 0.99
    # The oracle's action is a goal: the first goal, then (once within 0.01) the second.
    act, obs = episode["action"], episode["observation"]
    is_first = np.all(act == obs["pos_first_goal"], axis=-1)
    is_second = np.all(act == obs["pos_second_goal"], axis=-1)
    assert np.all(is_first | is_second)
    switched = np.cumsum(is_second, axis=1) > 0
    assert np.all(is_second == switched)  # never switches back


def test_multimodal_oracle_visits_both_orders():
    params = particle.EnvParams(dim=2)
    episode, m = oracle_rollouts(200, params, multimodal=True)
    act, obs = episode["action"], episode["observation"]
    starts_second = np.mean(np.all(act[:, 0] == obs["pos_second_goal"][:, 0], axis=-1))
    assert 0.3 < starts_second < 0.7
    # First-then-second episodes still solve the task; reversed ones end at the first goal.
    first_order = ~np.all(act[:, 0] == obs["pos_second_goal"][:, 0], axis=-1)
    assert float(np.asarray(m["success"])[first_order].mean()) >= 0.99
