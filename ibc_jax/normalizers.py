"""Normalisers as pytrees, as in the original IBC.

* observations: per-feature mean / std (`StandardNormalizer`);
* actions: min / max mapped to [-1, 1] for the energy model (`MinMaxNormalizer`), mean / std for
  MSE (`StandardNormalizer`);
* action sampling bounds: data min / max ± 5 % of the range, clipped to the environment's bounds
  (`sampling_bounds`), expressed in the same units as the actions they bound.

All are invertible (`normalize` ∘ `denormalize` = identity) and are plain data, so they live in the
agent state, get checkpointed with it, and pass through `jit`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

_EPS = 1e-6


def _as_2d(name: str, data: np.ndarray) -> np.ndarray:
    data = np.asarray(data, dtype=np.float32)
    if data.ndim != 2 or data.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty [N, dim] array, got shape {data.shape}")
    if not np.all(np.isfinite(data)):
        raise ValueError(f"{name} contains NaN or inf values")
    return data


@struct.dataclass
class StandardNormalizer:
    """x ↦ (x − mean) / std, per feature. `mean`, `std`: `[dim]`."""

    mean: jnp.ndarray
    std: jnp.ndarray

    @classmethod
    def fit(cls, data: np.ndarray, max_samples: int | None = 5000, name: str = "data"):
        """Statistics from (the first `max_samples` rows of) `data [N, dim]`, as the original."""
        data = _as_2d(name, data)
        if max_samples is not None:
            data = data[:max_samples]
        std = data.std(axis=0)
        return cls(jnp.asarray(data.mean(axis=0)), jnp.asarray(np.where(std < _EPS, 1.0, std)))

    @classmethod
    def identity(cls, dim: int):
        return cls(jnp.zeros((dim,), jnp.float32), jnp.ones((dim,), jnp.float32))

    def normalize(self, x: jnp.ndarray) -> jnp.ndarray:
        return (x - self.mean) / self.std

    def denormalize(self, x: jnp.ndarray) -> jnp.ndarray:
        return x * self.std + self.mean


@struct.dataclass
class MinMaxNormalizer:
    """x ↦ 2 (x − min) / (max − min) − 1, per feature: [min, max] → [-1, 1]."""

    min: jnp.ndarray
    max: jnp.ndarray

    @classmethod
    def fit(cls, data: np.ndarray, name: str = "actions"):
        data = _as_2d(name, data)
        low, high = data.min(axis=0), data.max(axis=0)
        # A constant dimension would divide by zero: give it a unit range around its value.
        flat = (high - low) < _EPS
        return cls(jnp.asarray(np.where(flat, low - 0.5, low)), jnp.asarray(np.where(flat, high + 0.5, high)))

    def normalize(self, x: jnp.ndarray) -> jnp.ndarray:
        return 2.0 * (x - self.min) / (self.max - self.min) - 1.0

    def denormalize(self, x: jnp.ndarray) -> jnp.ndarray:
        return (x + 1.0) * 0.5 * (self.max - self.min) + self.min


@struct.dataclass
class Bounds:
    """Axis-aligned box `[low, high]`, each `[act_dim]`."""

    low: jnp.ndarray
    high: jnp.ndarray

    @classmethod
    def create(cls, low, high, name: str = "bounds"):
        low = np.asarray(low, np.float32)
        high = np.asarray(high, np.float32)
        if low.shape != high.shape or low.ndim != 1:
            raise ValueError(f"{name}: low {low.shape} and high {high.shape} must be equal 1-D shapes")
        if np.any(high < low):
            bad = int(np.argmax(high < low))
            raise ValueError(f"{name}: max < min in dimension {bad} ({high[bad]} < {low[bad]})")
        return cls(jnp.asarray(low), jnp.asarray(high))

    def clip(self, x: jnp.ndarray) -> jnp.ndarray:
        return jnp.clip(x, self.low, self.high)

    def map(self, fn) -> Bounds:
        """Bounds under a monotone increasing per-dimension map (e.g. a normaliser)."""
        return Bounds(fn(self.low), fn(self.high))


def sampling_bounds(actions: np.ndarray, env_low, env_high, buffer: float = 0.05) -> Bounds:
    """Data min / max ± `buffer` × range, clipped to the environment's bounds `[env_low, env_high]`.

    `actions [N, act_dim]` in environment units; returns bounds in the same units.
    """
    env = Bounds.create(
        np.broadcast_to(np.asarray(env_low, np.float32), actions.shape[-1:]),
        np.broadcast_to(np.asarray(env_high, np.float32), actions.shape[-1:]),
        name="environment action bounds",
    )
    actions = _as_2d("actions", actions)
    low, high = actions.min(axis=0), actions.max(axis=0)
    margin = buffer * (high - low)
    return Bounds.create(
        np.clip(low - margin, env.low, env.high), np.clip(high + margin, env.low, env.high),
        name="sampling bounds",
    )


@struct.dataclass
class Normalization:
    """Everything an agent needs to map between environment and network units.

    `obs`: observation normaliser; `act`: action normaliser (min/max for IBC, mean/std for MSE);
    `bounds`: action sampling bounds in *network* (normalised) units; `env_bounds`: the
    environment's action bounds in environment units (policies clip their output to them).
    """

    obs: StandardNormalizer
    act: MinMaxNormalizer | StandardNormalizer
    bounds: Bounds
    env_bounds: Bounds


def fit_normalization(
    observations: np.ndarray,
    actions: np.ndarray,
    env_low,
    env_high,
    action_norm: str = "minmax",
    buffer: float = 0.05,
    max_obs_samples: int | None = 5000,
) -> Normalization:
    """Normalisation from training data `observations [N, obs_dim]`, `actions [N, act_dim]`."""
    if len(observations) != len(actions):
        raise ValueError(
            f"observations ({len(observations)}) and actions ({len(actions)}) differ in length"
        )
    if action_norm == "minmax":
        act = MinMaxNormalizer.fit(actions)
    elif action_norm == "standard":
        act = StandardNormalizer.fit(actions, max_samples=None, name="actions")
    else:
        raise ValueError(f"action_norm must be 'minmax' or 'standard', got {action_norm!r}")
    raw_bounds = sampling_bounds(actions, env_low, env_high, buffer)
    env_bounds = Bounds.create(
        np.broadcast_to(np.asarray(env_low, np.float32), raw_bounds.low.shape),
        np.broadcast_to(np.asarray(env_high, np.float32), raw_bounds.low.shape),
        name="environment action bounds",
    )
    return Normalization(
        obs=StandardNormalizer.fit(observations, max_obs_samples, name="observations"),
        act=act,
        bounds=raw_bounds.map(act.normalize),
        env_bounds=env_bounds,
    )
