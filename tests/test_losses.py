"""Losses against independent computations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax import losses


def test_info_nce_equals_cross_entropy_with_true_action_last():
    rng = np.random.default_rng(0)
    energies = rng.normal(size=(6, 9)).astype(np.float32)
    temperature = 0.7
    logits = -energies / temperature
    logp = logits - np.log(np.exp(logits - logits.max(1, keepdims=True)).sum(1, keepdims=True)) \
        - logits.max(1, keepdims=True)
    want = -logp[:, -1]
    np.testing.assert_allclose(losses.info_nce(jnp.asarray(energies), temperature), want, rtol=1e-5)


def test_info_nce_is_small_when_true_action_has_lowest_energy():
    energies = jnp.array([[5.0, 5.0, 5.0, -5.0]])
    assert float(losses.info_nce(energies)[0]) < 1e-3
    assert float(losses.info_nce(-energies)[0]) > 9.0


def linear_energy(w):
    """E(o, a) = a · w for every observation: dE/da = w everywhere."""
    return lambda obs, actions: jnp.sum(actions * w, axis=-1)


def test_gradient_penalty_is_zero_within_margin():
    obs, actions = jnp.zeros((3, 2)), jnp.ones((3, 4, 2))
    cfg = losses.GradientPenaltyConfig(norm="inf", margin=1.0)
    penalty = losses.gradient_penalty(linear_energy(jnp.array([0.5, -0.9])), obs, actions, cfg)
    np.testing.assert_array_equal(penalty, np.zeros(3))


@pytest.mark.parametrize("norm, value", [("inf", 3.0), ("1", 5.0), ("2", np.sqrt(13.0))])
def test_gradient_penalty_matches_hand_computation(norm, value):
    w = jnp.array([2.0, -3.0])
    cfg = losses.GradientPenaltyConfig(norm=norm, margin=1.0, weight=0.5)
    penalty = losses.gradient_penalty(linear_energy(w), jnp.zeros((2, 1)), jnp.ones((2, 3, 2)), cfg)
    np.testing.assert_allclose(penalty, [0.5 * (value - 1.0) ** 2] * 2, rtol=1e-5)


def test_gradient_penalty_second_order_gradient_reaches_weights():
    cfg = losses.GradientPenaltyConfig(norm="inf", margin=1.0, weight=1.0)

    def loss(w):
        return losses.gradient_penalty(linear_energy(w), jnp.zeros((1, 1)), jnp.ones((1, 2, 2)),
                                       cfg).sum()

    # d/dw (|w_2| - 1)² = 2 (3 - 1) sign(w_2) for w = [2, -3]; w_1 is not the max.
    np.testing.assert_allclose(jax.grad(loss)(jnp.array([2.0, -3.0])), [0.0, -4.0], rtol=1e-5)


def test_mse_per_example():
    pred = jnp.array([[1.0, 2.0], [0.0, 0.0]])
    target = jnp.array([[0.0, 0.0], [0.0, 3.0]])
    np.testing.assert_allclose(losses.mse(pred, target), [2.5, 4.5], rtol=1e-6)


def test_bad_penalty_norm_names_field():
    with pytest.raises(ValueError, match="gradient_penalty.norm"):
        losses.GradientPenaltyConfig(norm="3")
