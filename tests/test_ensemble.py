"""`ibc_jax.agents.ensemble`: the mean energy / the mean prediction of stacked members,
checked against each member computed on its own."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.agents import IBCAgent, IBCConfig, InferenceConfig, MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.agents.ensemble import (
    IBCEnsemble,
    MSEEnsemble,
    ensemble_of,
    num_members,
    stack_states,
)
from ibc_jax.normalizers import fit_normalization

OBS, ACT = 3, 2


def _norm(agent):
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(64, OBS)), rng.uniform(-1, 1, (64, ACT))
    return fit_normalization(obs, act, -1.0, 1.0, agent.action_norm)


def _members(agent, k=3):
    norm = _norm(agent)
    return [agent.init(jax.random.key(i), norm) for i in range(k)]


def test_the_ensemble_energy_is_the_mean_of_the_members_energies():
    agent = IBCAgent(IBCConfig(network=NetworkConfig(width=16, depth=2)), OBS, ACT)
    states = _members(agent)
    ens = ensemble_of(agent)
    assert isinstance(ens, IBCEnsemble)
    stacked = stack_states(states)
    assert num_members(stacked) == 3
    obs = jnp.asarray(np.random.default_rng(1).normal(size=OBS), jnp.float32)
    actions = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (50, ACT)), jnp.float32)
    got = ens.energy_fn(stacked.variables())(obs, actions)
    each = np.stack([agent.energy_fn(s.variables())(obs, actions) for s in states])
    np.testing.assert_allclose(got, each.mean(0), rtol=1e-5, atol=1e-5)
    # the members differ, so the mean is none of them
    assert np.abs(each[0] - each[1]).max() > 1e-3


def test_an_ensemble_of_identical_members_acts_as_the_member():
    cfg = IBCConfig(network=NetworkConfig(width=16, depth=2),
                    inference=InferenceConfig(sampler="uniform", num_action_samples=256))
    agent = IBCAgent(cfg, OBS, ACT)
    state = _members(agent, 1)[0]
    obs = jnp.ones(OBS, jnp.float32)
    key = jax.random.key(5)
    one = agent.act(state, obs, key)
    twice = ensemble_of(agent).act(stack_states([state, state]), obs, key)
    np.testing.assert_allclose(twice, one, atol=1e-6)


def test_the_mse_ensemble_averages_the_members_predictions():
    agent = MSEAgent(MSEConfig(network=NetworkConfig(width=16, depth=2, dropout_rate=0.0)),
                     OBS, ACT)
    states = _members(agent)
    ens = ensemble_of(agent)
    assert isinstance(ens, MSEEnsemble)
    obs = jnp.asarray(np.random.default_rng(3).normal(size=(4, OBS)), jnp.float32)
    got = ens.act(stack_states(states), obs)
    each = np.stack([agent.act(s, obs) for s in states])
    np.testing.assert_allclose(got, each.mean(0), rtol=1e-5, atol=1e-5)


def test_no_members_and_unknown_agents_are_refused():
    with pytest.raises(ValueError, match="no members"):
        stack_states([])
    with pytest.raises(TypeError, match="no ensemble"):
        ensemble_of(object())
