"""IBC counter-example chains: persistent buffers, near-expert starts, warm-started inference."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax import samplers
from ibc_jax.agents import (
    ChainConfig,
    IBCAgent,
    IBCConfig,
    InferenceConfig,
    NetworkConfig,
    WarmStartConfig,
)
from ibc_jax.checkpoints import restore_latest
from ibc_jax.errors import UserError
from ibc_jax.normalizers import Bounds, fit_normalization
from ibc_jax.training import TrainConfig, train

TARGET = jnp.array([0.3, 0.4])
BOUNDS = Bounds.create([-1.0, -1.0], [1.0, 1.0])


def quadratic(obs, actions):
    """E(a) = 10 ‖a − [0.3, 0.4]‖², independent of the observation."""
    del obs
    return 10.0 * jnp.sum((actions - TARGET) ** 2, axis=-1)


def mean_distance(actions):
    return float(jnp.mean(jnp.linalg.norm(actions - TARGET, axis=-1)))


RNG = np.random.default_rng(0)
X = RNG.uniform(-1, 1, (256, 3)).astype(np.float32)
DATA = {"observation": X, "action": np.tanh(X[:, :2]).astype(np.float32)}
NORM = fit_normalization(DATA["observation"], DATA["action"], -1.0, 1.0, action_norm="minmax")
PERSISTENT = IBCConfig(
    network=NetworkConfig(width=16, depth=2), num_counter_examples=4,
    langevin=samplers.LangevinConfig(num_iterations=3),
    inference=InferenceConfig(num_action_samples=16),
    chains=ChainConfig(persistent=True, restart_fraction=0.25),
)


def test_persistent_chains_reach_a_quadratic_minimum_that_short_cold_chains_miss():
    """Five Langevin iterations from uniform (the original schedule cut to 5) stop far from the
    minimum; the same five iterations continued from a persistent buffer reach it within six
    visits, i.e. 30 gradient evaluations per chain."""
    cfg = samplers.LangevinConfig(num_iterations=5, noise_scale=0.1)
    agent = IBCAgent(dataclasses.replace(PERSISTENT, chains=ChainConfig(persistent=True,
                                                                          restart_fraction=0.0)),
                     3, 2)
    obs = jnp.zeros((8, 3))
    uniform = samplers.uniform(jax.random.key(0), BOUNDS, (8, 64))
    run = jax.jit(lambda a, k: samplers.langevin_batch(quadratic, obs, a, k, BOUNDS, cfg)[0])
    cold = run(uniform, jax.random.key(1))
    assert mean_distance(cold) > 0.2
    chains = uniform
    for visit in range(6):
        k_uniform, k_restart, k_near, k_chain = jax.random.split(jax.random.key(10 + visit), 4)
        start = agent.chain_starts(samplers.uniform(k_uniform, BOUNDS, (8, 64)), BOUNDS,
                                   k_restart, k_near, chains=chains)
        np.testing.assert_array_equal(start, chains)  # restart_fraction 0: all from the buffer
        chains = run(start, k_chain)
    assert mean_distance(chains) < 0.05


def test_restarts_and_near_expert_starts_follow_the_config():
    agent = IBCAgent(dataclasses.replace(PERSISTENT, chains=ChainConfig(
        persistent=True, restart_fraction=0.3, fraction_near_expert=0.5, near_expert_std=0.01)),
        3, 2)
    b, c = 512, 8
    uniform = jnp.full((b, c, 2), -0.9)
    buffer = jnp.full((b, c, 2), 0.9)
    expert = jnp.tile(jnp.array([[0.1, -0.2]]), (b, 1))
    start = np.asarray(agent.chain_starts(uniform, BOUNDS, jax.random.key(0), jax.random.key(1),
                                          expert=expert, chains=buffer))
    near, rest = start[:, :4], start[:, 4:]
    assert np.abs(near - np.asarray(expert)[:, None]).max() < 0.06  # 6 σ
    restarted = np.all(rest == -0.9, axis=-1)
    assert np.all(restarted | np.all(rest == 0.9, axis=-1))
    assert 0.25 < restarted.mean() < 0.35  # 2048 draws of p = 0.3: σ ≈ 0.01


def test_persistent_chains_are_trained_checkpointed_and_resumed_bit_exactly(tmp_path):
    agent = IBCAgent(PERSISTENT, 3, 2)
    fresh = lambda: agent.init(jax.random.key(0), NORM, num_examples=len(X))
    cfg = TrainConfig(num_steps=40, batch_size=32, log_every=10, checkpoint_every=20)
    full, full_hist = train(agent, fresh(), DATA, cfg, workdir=str(tmp_path / "a"), progress=False)
    killed = str(tmp_path / "b")
    train(agent, fresh(), DATA, dataclasses.replace(cfg, num_steps=20), workdir=killed,
          progress=False)  # killed after step 20
    resumed, resumed_hist = train(agent, fresh(), DATA, cfg, workdir=killed, progress=False)
    initial = np.asarray(fresh().sampler_state["chains"])
    chains = np.asarray(full.sampler_state["chains"])
    assert chains.shape == (len(X), 4, 2)
    assert np.mean(np.any(chains != initial, axis=(1, 2))) > 0.9  # 40 × 32 draws of 256 rows
    np.testing.assert_array_equal(resumed.sampler_state["chains"], chains)
    jax.tree_util.tree_map(np.testing.assert_array_equal, full.params, resumed.params)
    assert resumed_hist == full_hist[2:]
    restored = restore_latest(killed, fresh())
    np.testing.assert_array_equal(restored.sampler_state["chains"], chains)


def test_persistent_chains_need_the_training_set_size():
    agent = IBCAgent(PERSISTENT, 3, 2)
    with pytest.raises(UserError, match="num_examples"):
        agent.init(jax.random.key(0), NORM)
    state = agent.init(jax.random.key(0), NORM, num_examples=100)
    with pytest.raises(ValueError, match="persistent chains cover 100"):
        train(agent, state, DATA, TrainConfig(num_steps=2, batch_size=8, log_every=1,
                                             checkpoint_every=0), progress=False)


def test_warm_started_inference_equals_cold_inference_without_a_previous_action():
    warm_cfg = dataclasses.replace(PERSISTENT, chains=ChainConfig(), inference=InferenceConfig(
        num_action_samples=16, warm_start=WarmStartConfig(num_warm_samples=4,
                                                          num_uniform_samples=2)))
    cold_agent = IBCAgent(dataclasses.replace(warm_cfg, inference=InferenceConfig(16)), 3, 2)
    warm_agent = IBCAgent(warm_cfg, 3, 2)
    state = warm_agent.init(jax.random.key(0), NORM)
    obs, key = jnp.asarray(X[:5]), jax.random.key(3)
    cold = np.asarray(cold_agent.act(state, obs, key))
    np.testing.assert_array_equal(warm_agent.act(state, obs, key), cold)
    np.testing.assert_array_equal(warm_agent.act(state, obs, key, previous=None), cold)
    warm = np.asarray(warm_agent.act(state, obs, key, previous=cold))
    assert warm.shape == cold.shape and not np.array_equal(warm, cold)


def test_warm_started_inference_stays_at_a_known_minimum():
    """With E = the quadratic above, chains started at the minimum stay near it; a cold search
    with the same budget (10 samples × 3 iterations) lands much farther away."""
    ws = WarmStartConfig(num_warm_samples=8, num_uniform_samples=2, std=0.02, num_iterations=3)
    agent = IBCAgent(dataclasses.replace(PERSISTENT, chains=ChainConfig(),
                                         inference=InferenceConfig(num_action_samples=10,
                                                                   warm_start=ws)), 3, 2)
    norm = fit_normalization(X, np.tile(np.array([[-1.0, -1.0], [1.0, 1.0]], np.float32),
                                        (128, 1)), -1.0, 1.0, action_norm="minmax")
    obs_n = jnp.zeros((64, 3))
    previous = jnp.tile(TARGET, (64, 1))
    actions, energies = agent._warm_chains(quadratic, obs_n, norm, norm.act.normalize(previous),
                                           jax.random.key(0), jax.random.key(1))
    warm_error = jnp.abs(norm.act.denormalize(samplers.best_sample(actions, energies)) - TARGET)
    cold = samplers.uniform(jax.random.key(2), norm.bounds, (64, 10))
    cold, cold_energies = samplers.langevin_batch(
        quadratic, obs_n, cold, jax.random.key(3), norm.bounds,
        dataclasses.replace(agent.config.langevin, num_iterations=3))
    cold_error = jnp.abs(norm.act.denormalize(samplers.best_sample(cold, cold_energies)) - TARGET)
    assert float(jnp.max(warm_error)) < 0.05  # the chains' own noise: 3 steps of 0.01 σ
    assert float(jnp.mean(warm_error)) < 0.25 * float(jnp.mean(cold_error))


SHORT_RUN = samplers.LangevinConfig(num_iterations=10, stepsize_init=1.0, noise_scale=0.3,
                                    delta_action_clip=0.5)  # the particle Langevin `cpu` chains


def schedule_moments(cfg):
    """(Σ stepsize_i, Σ (stepsize_i · noise_scale)²) over a chain: its total drift per unit
    gradient and its total injected noise variance (original noise form)."""
    i = np.arange(cfg.num_iterations)
    steps = np.asarray(samplers.polynomial_stepsize(i, cfg.num_iterations, cfg.stepsize_init,
                                                    cfg.stepsize_final, cfg.stepsize_power))
    return steps.sum(), ((steps * cfg.noise_scale) ** 2).sum()


def test_short_run_schedule_matches_the_original_chain_in_ten_steps():
    """The CPU chains: 10 iterations whose summed drift and noise variance match the original
    100-iteration schedule within 10 % (cut to 10 iterations the original drifts 10× less)."""
    drift, noise = schedule_moments(SHORT_RUN)
    ref_drift, ref_noise = schedule_moments(samplers.LangevinConfig())
    cut_drift, _ = schedule_moments(samplers.LangevinConfig(num_iterations=10))
    assert abs(drift / ref_drift - 1) < 0.1 and abs(noise / ref_noise - 1) < 0.1
    assert cut_drift < 0.12 * ref_drift


def test_short_run_chains_reach_a_quadratic_minimum_in_ten_gradient_evaluations():
    """From uniform starts: the original schedule reaches the minimum of the quadratic in 100
    gradient evaluations and misses it in 10; the short-run schedule reaches it in 10.
    (Measured: mean distance 0.022 / 0.267 / 0.028, Intel Xeon.)"""
    obs = jnp.zeros((8, 3))
    init = samplers.uniform(jax.random.key(0), BOUNDS, (8, 256))
    distance = {}
    for name, cfg in (("original", samplers.LangevinConfig()),
                      ("cut", samplers.LangevinConfig(num_iterations=10)),
                      ("short", SHORT_RUN)):
        final, _ = samplers.langevin_batch(quadratic, obs, init, jax.random.key(1), BOUNDS, cfg)
        distance[name] = mean_distance(final)
    assert distance["original"] < 0.05 and distance["short"] < 0.05
    assert distance["cut"] > 0.15


M1, M2 = jnp.array([-0.5, -0.5]), jnp.array([0.5, 0.5])


def two_minima(obs, actions):
    """Minima at M1 (energy 0) and M2 (energy 0.2): M1 is the lowest, M2 nearly as low."""
    del obs
    e1 = 10.0 * jnp.sum((actions - M1) ** 2, axis=-1)
    e2 = 10.0 * jnp.sum((actions - M2) ** 2, axis=-1) + 0.2
    return jnp.minimum(e1, e2)


# Noise-free descent (step 0.02 × gradient 10 d: ×0.8 per step) so both minima are found.
NOISELESS = samplers.LangevinConfig(num_iterations=30, noise_scale=0.0, grad_scale=0.5,
                                    stepsize_init=0.02, stepsize_final=0.02,
                                    delta_action_clip=0.5)


class TwoMinimaAgent(IBCAgent):
    def energy_fn(self, variables):
        return two_minima


@pytest.mark.parametrize("coherence, previous, expected", [
    (0.0, M2, M1),    # without coherence: the lowest energy, wherever the last plan was
    (1.0, M2, M2),    # with it: the near-equal mode the last plan committed to
    (1.0, M1, M1),
    (1.0, None, M1),  # no previous action: cold inference
])
def test_coherent_selection_keeps_the_mode_of_the_previous_action(coherence, previous, expected):
    agent = TwoMinimaAgent(dataclasses.replace(
        PERSISTENT, chains=ChainConfig(),
        inference=InferenceConfig(num_action_samples=64, coherence=coherence,
                                  langevin=NOISELESS)), 3, 2)
    norm = fit_normalization(X, np.tile(np.array([[-1.0, -1.0], [1.0, 1.0]], np.float32),
                                        (128, 1)), -1.0, 1.0, action_norm="minmax")
    state = agent.init(jax.random.key(0), norm)
    obs = jnp.asarray(X[:16])
    prev = None if previous is None else jnp.tile(previous, (16, 1))
    action = np.asarray(agent.act(state, obs, jax.random.key(1), previous=prev))
    np.testing.assert_allclose(action, np.tile(np.asarray(expected), (16, 1)), atol=0.1)


def test_coherence_without_a_previous_action_is_cold_inference():
    cfg = dataclasses.replace(PERSISTENT, chains=ChainConfig())
    cold = IBCAgent(dataclasses.replace(cfg, inference=InferenceConfig(16)), 3, 2)
    coherent = IBCAgent(dataclasses.replace(cfg, inference=InferenceConfig(16, coherence=2.0)),
                        3, 2)
    state = cold.init(jax.random.key(0), NORM)
    obs, key = jnp.asarray(X[:5]), jax.random.key(3)
    np.testing.assert_array_equal(coherent.act(state, obs, key), cold.act(state, obs, key))
    with pytest.raises(UserError, match="coherence"):
        InferenceConfig(coherence=-1.0)


def test_averaged_inference_takes_the_mean_of_the_best_samples():
    """Average 1 is the lowest energy (M1); averaging all 64 samples of the two-minimum energy
    lands between the minima (the chains end at both), at the mean of the final samples."""
    base = dataclasses.replace(PERSISTENT, chains=ChainConfig())
    norm = fit_normalization(X, np.tile(np.array([[-1.0, -1.0], [1.0, 1.0]], np.float32),
                                        (128, 1)), -1.0, 1.0, action_norm="minmax")
    obs, key = jnp.asarray(X[:16]), jax.random.key(1)

    def act(average, temperature=0.0):
        agent = TwoMinimaAgent(dataclasses.replace(base, inference=InferenceConfig(
            num_action_samples=64, langevin=NOISELESS, average=average,
            average_temperature=temperature)), 3, 2)
        state = agent.init(jax.random.key(0), norm)
        best, w = agent.best_actions(state, obs, key)
        assert best.shape == (16, average, 2) and w.shape == (16, average)
        np.testing.assert_allclose(np.asarray(w).sum(-1), 1.0, rtol=1e-5)
        return np.asarray(agent.act(state, obs, key))

    np.testing.assert_allclose(act(1), np.tile(np.asarray(M1), (16, 1)), atol=0.1)
    mean = act(64)
    d1, d2 = (np.linalg.norm(mean - np.asarray(m), axis=-1) for m in (M1, M2))
    gap = float(np.linalg.norm(np.asarray(M1) - np.asarray(M2)))
    assert (d1 > 0.1 * gap).all() and (d2 > 0.1 * gap).all() and (d1 + d2 < 1.2 * gap).all()
    # Boltzmann weights: a cold temperature lets the lowest minimum (M1, 0.2 below M2)
    # decide; a hot one is the uniform mean.
    np.testing.assert_allclose(act(64, temperature=0.01), np.tile(np.asarray(M1), (16, 1)),
                               atol=0.1)
    np.testing.assert_allclose(act(64, temperature=1e4), mean, atol=1e-4)
    with pytest.raises(UserError, match="inference.average"):
        InferenceConfig(num_action_samples=8, average=9)
    with pytest.raises(UserError, match="inference.average_temperature"):
        InferenceConfig(average_temperature=-1.0)
