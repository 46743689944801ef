"""Samplers against hand computations and a known quadratic energy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax import samplers
from ibc_jax.normalizers import Bounds

TARGET = jnp.array([0.3, 0.4])
BOUNDS = Bounds.create([-1.0, -1.0], [1.0, 1.0])


def quadratic(obs, actions):
    """E(a) = 10 ‖a − [0.3, 0.4]‖², independent of the observation."""
    del obs
    return 10.0 * jnp.sum((actions - TARGET) ** 2, axis=-1)


def test_polynomial_stepsize_matches_hand_computation():
    n, init, final, power = 5, 0.1, 1e-5, 2.0
    got = [float(samplers.polynomial_stepsize(i, n, init, final, power)) for i in range(n)]
    want = [(init - final) * (1 - i / (n - 1)) ** power + final for i in range(n)]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert got[0] == pytest.approx(init) and got[-1] == pytest.approx(final)


def test_one_langevin_step_matches_hand_computation():
    cfg = samplers.LangevinConfig(num_iterations=1, noise_scale=0.5, delta_action_clip=0.1)
    actions = jnp.array([[0.0, 0.0], [0.9, -0.2]])
    grad = jnp.array([[1.0, -0.4], [0.2, 0.0]])
    noise = jnp.array([[0.1, 0.3], [-2.0, 0.5]])
    step = 0.1
    got = samplers.langevin_step(actions, grad, noise, step, BOUNDS, cfg, cfg.noise_scale)
    # By hand: delta = 0.1 * (0.5 * grad + 0.5 * noise), clipped to ±0.1 * 0.5 * 2 = ±0.1.
    delta = np.array([[0.1 * (0.5 + 0.05), 0.1 * (-0.2 + 0.15)], [0.1 * (0.1 - 1.0), 0.1 * 0.25]])
    delta = np.clip(delta, -0.1, 0.1)
    want = np.clip(np.asarray(actions) - delta, -1, 1)
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_textbook_noise_form_scales_noise_by_sqrt_two_step():
    cfg = samplers.LangevinConfig(noise_form="textbook", delta_action_clip=10.0)
    a = jnp.zeros((1, 2))
    got = samplers.langevin_step(a, jnp.zeros((1, 2)), jnp.ones((1, 2)), 0.01, BOUNDS, cfg, 1.0)
    np.testing.assert_allclose(got, -np.sqrt(2 * 0.01 * 0.5) * np.ones((1, 2)), rtol=1e-6)


def test_delta_clip_bounds_each_dimension():
    cfg = samplers.LangevinConfig(delta_action_clip=0.1)
    bounds = Bounds.create([0.0, -5.0], [1.0, 5.0])
    a = jnp.array([[0.5, 0.0]])
    got = samplers.langevin_step(a, jnp.array([[100.0, 100.0]]), jnp.zeros((1, 2)), 1.0, bounds, cfg, 0)
    np.testing.assert_allclose(got, [[0.5 - 0.05, 0.0 - 0.5]], rtol=1e-6)


def test_langevin_converges_to_quadratic_minimum():
    cfg = samplers.LangevinConfig(num_iterations=100, noise_scale=0.1)
    init = samplers.uniform(jax.random.key(0), BOUNDS, (4, 64))
    obs = jnp.zeros((4, 3))
    actions, energies = jax.jit(
        lambda o, a, k: samplers.langevin_batch(quadratic, o, a, k, BOUNDS, cfg)
    )(obs, init, jax.random.key(1))
    assert actions.shape == (4, 64, 2) and energies.shape == (4, 64)
    best = samplers.best_sample(actions, energies)
    np.testing.assert_allclose(best, np.tile(TARGET, (4, 1)), atol=0.02)
    # The whole population moved towards the minimum, not just the best sample.
    assert float(jnp.mean(jnp.linalg.norm(actions - TARGET, axis=-1))) < 0.1


def test_langevin_chain_and_second_pass():
    cfg = samplers.LangevinConfig(num_iterations=7, optimize_again=True, again_num_iterations=3)
    init = samplers.uniform(jax.random.key(0), BOUNDS, (5,))
    actions, energies, chain = samplers.langevin(
        quadratic, jnp.zeros(3), init, jax.random.key(2), BOUNDS, cfg, return_chain=True
    )
    assert chain.shape == (10, 5, 2)
    np.testing.assert_array_equal(chain[-1], actions)
    np.testing.assert_allclose(energies, quadratic(None, actions), rtol=1e-6)
    assert float(jnp.max(jnp.abs(actions))) <= 1.0


def test_resample_indices_follow_the_softmax():
    logits = jnp.log(jnp.array([0.1, 0.0, 0.6, 0.3]) + 1e-30)  # index 1 has probability 0
    idx = np.asarray(samplers.resample_indices(jax.random.key(0), logits, 200_000))
    freq = np.bincount(idx, minlength=4) / idx.size
    # Binomial standard error at p = 0.6 and n = 2e5 is 0.0011: 5 sigma.
    np.testing.assert_allclose(freq, [0.1, 0.0, 0.6, 0.3], atol=0.0055)
    assert idx.min() >= 0 and idx.max() <= 3 and freq[1] == 0


def test_dfo_converges_to_quadratic_minimum():
    cfg = samplers.DFOConfig(num_iterations=6, noise_scale=0.33, noise_shrink=0.5, temperature=0.1)
    init = samplers.uniform(jax.random.key(3), BOUNDS, (2, 512))
    actions, energies = samplers.dfo_batch(quadratic, jnp.zeros((2, 1)), init, jax.random.key(4),
                                           BOUNDS, cfg)
    np.testing.assert_allclose(samplers.best_sample(actions, energies), np.tile(TARGET, (2, 1)),
                               atol=0.03)


def test_uniform_stays_in_bounds_and_covers_them():
    bounds = Bounds.create([0.0, -2.0], [1.0, 2.0])
    x = np.asarray(samplers.uniform(jax.random.key(0), bounds, (10_000,)))
    assert (x.min(axis=0) >= [0.0, -2.0]).all() and (x.max(axis=0) <= [1.0, 2.0]).all()
    np.testing.assert_allclose(x.mean(axis=0), [0.5, 0.0], atol=0.03)


def test_best_sample_takes_lowest_energy():
    actions = jnp.array([[[0.0], [1.0], [2.0]]])
    assert float(samplers.best_sample(actions, jnp.array([[3.0, -1.0, 0.5]]))[0, 0]) == 1.0


@pytest.mark.parametrize(
    "kwargs, field",
    [({"num_iterations": 0}, "num_iterations"), ({"noise_form": "fancy"}, "noise_form"),
     ({"stepsize_init": 0.0}, "stepsize_init")],
)
def test_bad_langevin_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        samplers.LangevinConfig(**kwargs)


def test_bad_dfo_config_names_the_field():
    with pytest.raises(ValueError, match="num_iterations"):
        samplers.DFOConfig(num_iterations=0)


def test_best_samples_against_numpy():
    rng = np.random.default_rng(4)
    actions = rng.normal(size=(3, 10, 2)).astype(np.float32)
    energies = rng.normal(size=(3, 10)).astype(np.float32)
    for m in (1, 3, 10):
        expected = np.stack([a[np.argsort(e)[:m]] for a, e in zip(actions, energies,
                                                                  strict=True)])
        got, got_e = samplers.best_samples(actions, energies, m)
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(got_e, np.sort(energies, axis=-1)[:, :m])
    np.testing.assert_array_equal(samplers.best_samples(actions, energies, 1)[0][:, 0],
                                  samplers.best_sample(actions, energies))
