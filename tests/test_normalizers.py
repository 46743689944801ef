"""Normalisers: round trips, fitted values and bounds."""

import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.normalizers import (
    Bounds,
    MinMaxNormalizer,
    StandardNormalizer,
    fit_normalization,
    sampling_bounds,
)

RNG = np.random.default_rng(0)
DATA = (RNG.normal(size=(500, 3)) * [1.0, 10.0, 0.1] + [0.0, 5.0, -2.0]).astype(np.float32)


def test_standard_normalizer_fits_and_round_trips():
    norm = StandardNormalizer.fit(DATA, max_samples=None)
    np.testing.assert_allclose(norm.mean, DATA.mean(0), rtol=1e-5)
    z = np.asarray(norm.normalize(DATA))
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z.std(0), 1.0, atol=1e-4)
    np.testing.assert_allclose(norm.denormalize(norm.normalize(DATA)), DATA, rtol=1e-5, atol=1e-5)


def test_standard_normalizer_uses_first_samples_only():
    norm = StandardNormalizer.fit(DATA, max_samples=10)
    np.testing.assert_allclose(norm.mean, DATA[:10].mean(0), rtol=1e-5)


def test_minmax_maps_range_to_unit_interval_and_round_trips():
    norm = MinMaxNormalizer.fit(DATA)
    z = np.asarray(norm.normalize(DATA))
    np.testing.assert_allclose(z.min(0), -1.0, atol=1e-6)
    np.testing.assert_allclose(z.max(0), 1.0, atol=1e-6)
    np.testing.assert_allclose(norm.denormalize(z), DATA, rtol=1e-5, atol=1e-5)


def test_constant_dimension_does_not_divide_by_zero():
    data = np.stack([np.full(10, 3.0), np.arange(10.0)], axis=1)
    for norm in (MinMaxNormalizer.fit(data), StandardNormalizer.fit(data)):
        z = np.asarray(norm.normalize(data))
        assert np.all(np.isfinite(z))
        np.testing.assert_allclose(norm.denormalize(z), data, atol=1e-5)


def test_sampling_bounds_add_buffer_and_clip_to_env():
    actions = np.array([[0.0, 0.2], [1.0, 0.6]], np.float32)
    b = sampling_bounds(actions, env_low=[0.0, 0.0], env_high=[1.0, 1.0], buffer=0.05)
    np.testing.assert_allclose(b.low, [0.0, 0.18], rtol=1e-5)  # 0 - 0.05 clipped to 0
    np.testing.assert_allclose(b.high, [1.0, 0.62], rtol=1e-5)


def test_fit_normalization_bounds_in_network_units():
    actions = np.array([[0.0], [2.0]], np.float32)
    norm = fit_normalization(np.zeros((2, 1)), actions, -10.0, 10.0)
    np.testing.assert_allclose(norm.bounds.low, [-1.1], rtol=1e-5)
    np.testing.assert_allclose(norm.bounds.high, [1.1], rtol=1e-5)
    np.testing.assert_allclose(norm.env_bounds.high, [10.0])


def test_bounds_reject_max_below_min():
    with pytest.raises(ValueError, match="dimension 1"):
        Bounds.create([0.0, 1.0], [1.0, 0.5])


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="NaN"):
        StandardNormalizer.fit(np.array([[np.nan]]))
    with pytest.raises(ValueError, match="differ in length"):
        fit_normalization(np.zeros((3, 1)), np.zeros((2, 1)), 0, 1)
    with pytest.raises(ValueError, match="action_norm"):
        fit_normalization(np.zeros((2, 1)), np.zeros((2, 1)), 0, 1, action_norm="robust")


def test_bounds_clip():
    b = Bounds.create([0.0], [1.0])
    np.testing.assert_array_equal(b.clip(jnp.array([[-1.0], [0.5], [2.0]])), [[0.0], [0.5], [1.0]])
