"""Gymnasium wrapper, and the scanned evaluator against a plain Python loop over it."""

import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ibc_jax import normalizers, rollout
from ibc_jax.agents import MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.tasks.particle import env as particle
from ibc_jax.tasks.particle.gym import ENV_ID, flatten_observation


def test_check_env_and_render():
    env = gym.make(ENV_ID, dim=2, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    assert (img < 255).any()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_flatten_observation_matches_data_layout():
    env = gym.make(ENV_ID, dim=3)
    obs, _ = env.reset(seed=5)
    flat = flatten_observation(obs)
    assert flat.shape == (12,)
    np.testing.assert_array_equal(flat[:3], obs["pos_agent"])
    np.testing.assert_array_equal(flat[9:], obs["vel_agent"])


def loop_metrics(env, act, seed, num_episodes, seq=2):
    """Plain Python loop over the gymnasium env; `act(carry, obs, hist, key)` as a Policy."""
    out = []
    for i in range(num_episodes):
        _, k_init, k_act = rollout.episode_keys(jax.random.key(seed + i))
        obs, _ = env.reset(seed=seed + i)
        hist = [flatten_observation(obs)] * seq
        carry = act.init(k_init, obs, np.concatenate(hist))
        for t in range(50):
            action, carry = act.act(carry, obs, np.concatenate(hist), jax.random.fold_in(k_act, t))
            obs, _, terminated, truncated, info = env.step(np.asarray(action))
            hist = hist[1:] + [flatten_observation(obs)]
        assert truncated and not terminated
        out.append([info[k] for k in particle.METRIC_KEYS])
    return dict(zip(particle.METRIC_KEYS, np.asarray(out, np.float32).T, strict=True))


def assert_same(policy_fn, state, loop_policy, seed, n, exact=True):
    """Per-episode metrics of the scan equal the loop's; the jitted evaluator's means too.

    A network evaluated on a batch of episodes may round differently (1 ulp) from one on a
    single observation, so learned policies are compared to 1e-6 (success exactly).
    """
    params = particle.EnvParams(dim=2)
    _, final = rollout.make_rollout(particle.ENV, policy_fn)(state, params,
                                                             rollout.seed_keys(seed, n))
    per_episode = particle.episode_metrics(final, params)
    means = particle.make_evaluator(policy_fn, params, n, seed)(state)
    looped = loop_metrics(gym.make(ENV_ID, dim=2).unwrapped, loop_policy, seed, n)
    for k in particle.METRIC_KEYS:
        if exact or k == "success":
            np.testing.assert_array_equal(np.asarray(per_episode[k]), looped[k], err_msg=k)
        else:
            np.testing.assert_allclose(np.asarray(per_episode[k]), looped[k], rtol=1e-6)
        np.testing.assert_allclose(means[k], looped[k].mean(), rtol=1e-6, err_msg=k)
    return looped


def test_scan_evaluator_equals_python_loop_oracle():
    jit_act = jax.jit(lambda c, o: particle.oracle_act(c, o))
    policy = rollout.Policy(init=lambda k, o, h: particle.oracle_reset(k),
                            act=lambda c, o, h, k: jit_act(c, o))
    looped = assert_same(lambda _: particle.oracle_policy(), 0, policy, 100, 6)
    assert looped["success"].mean() == 1.0


def test_scan_evaluator_equals_python_loop_mse_agent():
    rng = np.random.default_rng(0)
    obs, act = rng.uniform(size=(64, 16)), rng.uniform(size=(64, 2))
    agent = MSEAgent(MSEConfig(network=NetworkConfig(width=16)), 16, 2)
    state = agent.init(jax.random.key(0), normalizers.fit_normalization(obs, act, 0, 1, "standard"))
    jit_act = jax.jit(agent.act)
    policy = rollout.Policy(init=lambda k, o, h: 0,
                            act=lambda c, o, h, k: (jit_act(state, h, k), c))
    assert_same(lambda s: rollout.agent_policy(agent, s), state, policy, 7, 4, exact=False)
