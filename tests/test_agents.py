"""Agents: MSE fits a linear map; IBC keeps both branches of a bimodal map where MSE averages."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax import samplers
from ibc_jax.agents import IBCAgent, IBCConfig, InferenceConfig, MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.normalizers import fit_normalization
from ibc_jax.samplers import LangevinConfig
from ibc_jax.training import TrainConfig, train


def bimodal_data(n=4096, seed=0):
    """y = +x or −x with equal probability, x ∈ [−1, 1]."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    y = (x * rng.choice([-1.0, 1.0], (n, 1))).astype(np.float32)
    return {"observation": x, "action": y}


TINY_IBC = IBCConfig(
    network=NetworkConfig(width=64, depth=2),
    num_counter_examples=16,
    langevin=LangevinConfig(num_iterations=10),
    inference=InferenceConfig(num_action_samples=128),
)
TINY_MSE = MSEConfig(network=NetworkConfig(width=64, depth=2, dropout_rate=0.0))


def fit(agent, data, steps, seed=0, action_norm="minmax"):
    norm = fit_normalization(data["observation"], data["action"], -1.0, 1.0, action_norm=action_norm)
    state = agent.init(jax.random.key(seed), norm)
    cfg = TrainConfig(num_steps=steps, batch_size=128, seed=seed, log_every=steps, checkpoint_every=0)
    return train(agent, state, data, cfg, progress=False)


def branch_fractions(actions, x):
    """Fraction of predictions within 0.1 of either branch, and of the +x branch."""
    near_plus = np.abs(actions - x) < 0.1
    near_minus = np.abs(actions + x) < 0.1
    return float(np.mean(near_plus | near_minus)), float(np.mean(near_plus & ~near_minus))


def test_mse_step_fits_a_linear_map():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (2048, 3)).astype(np.float32)
    w = np.array([[1.0, -2.0], [0.5, 0.0], [0.0, 3.0]], np.float32)
    data = {"observation": x, "action": x @ w}
    agent = MSEAgent(TINY_MSE, 3, 2)
    norm = fit_normalization(x, x @ w, -10.0, 10.0, action_norm="standard")
    state, history = train(agent, agent.init(jax.random.key(0), norm), data,
                           TrainConfig(num_steps=600, batch_size=128, log_every=100,
                                       checkpoint_every=0), progress=False)
    assert history[-1]["train/loss"] < 0.05 * history[0]["train/loss"]
    test_x = rng.uniform(-0.8, 0.8, (100, 3)).astype(np.float32)
    np.testing.assert_allclose(agent.act(state, test_x), test_x @ w, atol=0.15)


def energy_landscape(agent, state, x, y):
    """Energies `[len(x), len(y)]` of every (x, y) pair, both in environment units."""
    norm = state.normalization
    obs = norm.obs.normalize(jnp.asarray(x))
    actions = norm.act.normalize(jnp.asarray(y)[:, None])
    grid = jnp.broadcast_to(actions[None], (len(x), len(y), 1))
    return np.asarray(agent.energies(state.variables(), obs, grid)[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ibc_learns_both_branches_as_energy_modes(seed):
    """The property itself, not one seed's argmin: y = +x and y = −x both lie below the mean
    y = 0 in energy, and actions *sampled* by the model's Langevin chains (before the argmin)
    land on both branches, in about the data's 50/50, for every x. (Measured on an Intel Xeon,
    seeds 0–3: median gap 0.52–0.59, 43–46 % of samples near a branch, share of +x 0.50–0.50,
    ≥ 12 % per branch at every x; the bounds below keep wide margins.)"""
    data = bimodal_data(seed=seed)
    ibc = IBCAgent(TINY_IBC, 1, 1)
    state, _ = fit(ibc, data, 400, seed=seed)
    x = np.linspace(-0.9, 0.9, 64, dtype=np.float32)[:, None]
    x = x[np.abs(x[:, 0]) > 0.3]  # near x = 0 the branches meet and every model is "near both"
    energy_at = lambda y: energy_landscape(ibc, state, x, np.asarray(y, np.float32))
    branch_energy = np.stack([np.diag(energy_at(x[:, 0])), np.diag(energy_at(-x[:, 0]))])
    gap = energy_at([0.0])[:, 0] - branch_energy  # [2, X]: how far each branch lies below y = 0
    assert np.all(gap > 0), gap.min(axis=1)
    assert np.all(np.median(gap, axis=1) > 0.25), np.median(gap, axis=1)

    norm = state.normalization
    init = samplers.uniform(jax.random.key(seed), norm.bounds, (len(x), 128))
    sampled, _ = samplers.langevin_batch(ibc.energy_fn(state.variables()),
                                         norm.obs.normalize(jnp.asarray(x)), init,
                                         jax.random.key(11), norm.bounds, TINY_IBC.langevin)
    sampled = np.asarray(norm.act.denormalize(sampled))[..., 0]  # [X, 128]
    near_plus, near_minus = np.abs(sampled - x) < 0.1, np.abs(sampled + x) < 0.1
    assert np.mean(near_plus | near_minus) > 0.3  # uniform samples would give 0.2
    plus_share = np.sum(near_plus) / np.sum(near_plus | near_minus)
    assert 0.35 < plus_share < 0.65, plus_share  # both branches carry mass, not one
    assert np.all(near_plus.mean(axis=1) > 0.04) and np.all(near_minus.mean(axis=1) > 0.04)

    keys = jax.random.split(jax.random.key(7), len(x))
    greedy = np.asarray(jax.vmap(lambda o, k: ibc.act(state, o, k))(x, keys))
    assert branch_fractions(greedy, x)[0] > 0.9  # the greedy policy picks a branch, never the mean


def test_mse_collapses_to_the_mean_of_a_bimodal_map():
    data = bimodal_data()
    mse = MSEAgent(TINY_MSE, 1, 1)
    mse_state, _ = fit(mse, data, 400, action_norm="standard")
    x = np.linspace(-0.9, 0.9, 64, dtype=np.float32)[:, None]
    x = x[np.abs(x[:, 0]) > 0.3]
    mse_actions = np.asarray(mse.act(mse_state, x))
    assert branch_fractions(mse_actions, x)[0] < 0.2
    assert np.mean(np.abs(mse_actions)) < 0.2  # the mean of ±x is 0


def test_training_is_reproducible_for_a_fixed_seed():
    data = bimodal_data(512)
    agent = IBCAgent(dataclasses.replace(TINY_IBC, network=NetworkConfig(width=16, depth=2)), 1, 1)
    (s1, h1), (s2, h2) = fit(agent, data, 20, seed=3), fit(agent, data, 20, seed=3)
    assert h1 == h2
    jax.tree_util.tree_map(np.testing.assert_array_equal, s1.params, s2.params)
    a1 = agent.act(s1, jnp.array([0.5]), jax.random.key(0))
    a2 = agent.act(s2, jnp.array([0.5]), jax.random.key(0))
    np.testing.assert_array_equal(a1, a2)
    s3, _ = fit(agent, data, 20, seed=4)
    assert not np.allclose(s1.params["Dense_0"]["kernel"], s3.params["Dense_0"]["kernel"])


def test_counter_example_split_and_samplers():
    cfg = dataclasses.replace(TINY_IBC, num_counter_examples=8, fraction_langevin=0.5,
                              fraction_dfo=0.25)
    assert cfg.counter_example_split() == (4, 2, 2)
    agent = IBCAgent(cfg, 1, 1)
    data = bimodal_data(256)
    state, history = fit(agent, data, 5)
    assert np.isfinite(history[-1]["train/loss"])
    norm = state.normalization
    counter, _ = agent.counter_examples(state.variables(), norm, jnp.zeros((3, 1)),
                                        jax.random.key(0))
    assert counter.shape == (3, 8, 1)
    assert np.all(np.asarray(counter) >= norm.bounds.low) and np.all(counter <= norm.bounds.high)


def test_policies_accept_single_and_batched_observations():
    data = bimodal_data(256)
    for agent, action_norm in ((IBCAgent(TINY_IBC, 1, 1), "minmax"),
                               (MSEAgent(TINY_MSE, 1, 1), "standard")):
        norm = fit_normalization(data["observation"], data["action"], -1.0, 1.0, action_norm)
        state = agent.init(jax.random.key(0), norm)
        assert agent.act(state, jnp.zeros(1), jax.random.key(0)).shape == (1,)
        assert agent.act(state, jnp.zeros((5, 1)), jax.random.key(0)).shape == (5, 1)
        with pytest.raises(ValueError, match="expects 1"):
            agent.act(state, jnp.zeros((5, 2)), jax.random.key(0))


def test_bad_batch_and_config_are_named():
    agent = MSEAgent(TINY_MSE, 2, 1)
    norm = fit_normalization(np.zeros((4, 2)), np.zeros((4, 1)), -1, 1, "standard")
    state = agent.init(jax.random.key(0), norm)
    with pytest.raises(ValueError, match="observation"):
        agent.train_step(state, {"observation": jnp.zeros((4, 3)), "action": jnp.zeros((4, 1))},
                         jax.random.key(0))
    with pytest.raises(KeyError, match="action"):
        agent.train_step(state, {"observation": jnp.zeros((4, 2))}, jax.random.key(0))
    with pytest.raises(ValueError, match="fraction_langevin"):
        IBCConfig(fraction_langevin=0.8, fraction_dfo=0.5)
    with pytest.raises(ValueError, match="num_counter_examples"):
        IBCConfig(num_counter_examples=0)
    with pytest.raises(ValueError, match="num_action_samples"):
        InferenceConfig(num_action_samples=0)


def test_refined_draws_land_on_the_mode_they_picked():
    """A stochastic draw among uniform candidates (T = 1) lands anywhere in its mode's basin;
    with `refine_iterations` it descends the energy from there: more draws land within 0.05
    of a branch, each lower in energy than before the descent, and both branches are still
    drawn (the descent stays in the mode the draw picked)."""
    data = bimodal_data(seed=0)
    ibc = IBCAgent(TINY_IBC, 1, 1)
    state, _ = fit(ibc, data, 400, seed=0)
    x = np.linspace(-0.9, 0.9, 256, dtype=np.float32)[:, None]
    x = x[np.abs(x[:, 0]) > 0.3]
    keys = jax.random.split(jax.random.key(3), len(x))
    out = {}
    for k in (0, 20):
        inference = dataclasses.replace(TINY_IBC.inference, sampler="uniform",
                                        sample_temperature=1.0, refine_iterations=k)
        agent = IBCAgent(dataclasses.replace(TINY_IBC, inference=inference), 1, 1)
        out[k] = np.asarray(jax.vmap(lambda o, key, a=agent: a.act(state, o, key))(x, keys))
    near = lambda y: np.minimum(np.abs(y - x), np.abs(y + x)) < 0.05
    assert near(out[20]).mean() > near(out[0]).mean() + 0.1, (near(out[0]).mean(),
                                                              near(out[20]).mean())
    energy = lambda y: np.asarray(jax.vmap(lambda o, a: ibc.energy_fn(state.variables())(
        state.normalization.obs.normalize(o), state.normalization.act.normalize(a)[None])[0])(
        jnp.asarray(x), jnp.asarray(y)))
    assert np.mean(energy(out[20]) <= energy(out[0]) + 1e-6) > 0.9
    plus = np.abs(out[20] - x) < 0.05
    assert 0.2 < plus.sum() / near(out[20]).sum() < 0.8      # both branches drawn


def test_known_candidates_are_scored_beside_the_uniform_draws():
    """With one uniform draw and three given candidates the greedy action is the lowest in
    energy of the four; candidates marked invalid are never chosen (the action is then the
    uniform draw, as without candidates)."""
    inference = dataclasses.replace(TINY_IBC.inference, sampler="uniform",
                                    num_action_samples=1)
    agent = IBCAgent(dataclasses.replace(TINY_IBC, inference=inference), 2, 2)
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(64, 2)), rng.uniform(-1, 1, size=(64, 2))
    state = agent.init(jax.random.key(0), fit_normalization(obs, act, -1.0, 1.0))
    energy = agent.energy_fn(state.variables())
    norm = state.normalization
    for i in range(8):
        o, key = jnp.asarray(obs[i], jnp.float32), jax.random.key(i)
        cands = jnp.asarray(rng.uniform(-0.9, 0.9, size=(3, 2)), jnp.float32)
        alone = agent.act(state, o, key)
        got = agent.act(state, o, key, candidates=cands)
        pool = jnp.concatenate([alone[None], cands])
        e = energy(norm.obs.normalize(o), norm.act.normalize(pool))
        np.testing.assert_allclose(got, pool[int(jnp.argmin(e))], atol=1e-5)
        none = agent.act(state, o, key, candidates=cands, candidates_valid=jnp.zeros(3, bool))
        np.testing.assert_allclose(none, alone, atol=1e-6)
