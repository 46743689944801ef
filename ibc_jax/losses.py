"""Losses of IBC and explicit BC: InfoNCE, the gradient penalty, and MSE.

Energies are "lower is better"; InfoNCE treats `-energy / temperature` as logits.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import optax

from ibc_jax.errors import UserError

GRAD_NORMS = ("inf", "1", "2")


def info_nce(energies: jnp.ndarray, temperature: float = 1.0) -> jnp.ndarray:
    """Per-example InfoNCE with the true action last.

    `energies [B, N + 1]` (N counter-examples, then the true action) → losses `[B]`, the
    cross-entropy of `softmax(-energies / temperature)` against a one-hot on index N.
    """
    logits = -energies / temperature
    return -jax.nn.log_softmax(logits, axis=-1)[:, -1]


@dataclasses.dataclass(frozen=True)
class GradientPenaltyConfig:
    """`weight * mean_candidates(clip(‖dE/da‖ - margin, 0, ∞)²)`, as the original's default."""

    norm: str = "inf"
    margin: float = 1.0
    weight: float = 1.0

    def __post_init__(self):
        if self.norm not in GRAD_NORMS:
            raise UserError(f"gradient_penalty.norm must be one of {GRAD_NORMS}, got {self.norm!r}")
        for name in ("weight", "margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise UserError(f"gradient_penalty.{name} must be a finite number >= 0, got "
                                f"{value}")


def grad_norm(grads: jnp.ndarray, norm: str) -> jnp.ndarray:
    """Norm over the last axis: `[..., A]` → `[...]`."""
    if norm == "inf":
        return jnp.max(jnp.abs(grads), axis=-1)
    if norm == "1":
        return jnp.sum(jnp.abs(grads), axis=-1)
    return jnp.sqrt(jnp.sum(grads**2, axis=-1) + 1e-12)


def gradient_penalty(
    energy_fn, obs: jnp.ndarray, actions: jnp.ndarray, cfg: GradientPenaltyConfig
) -> jnp.ndarray:
    """Per-example penalty on the slopes of `energy_fn(obs [B, D], actions [B, M, A]) -> [B, M]`.

    The derivative is taken w.r.t. the actions (which should be stop-gradient inputs); it stays
    differentiable w.r.t. the parameters `energy_fn` closes over, so the penalty's second-order
    gradient reaches the weights. Returns `[B]`.
    """
    grads = jax.grad(lambda a: jnp.sum(energy_fn(obs, a)))(actions)
    excess = jnp.clip(grad_norm(grads, cfg.norm) - cfg.margin, 0.0, None)
    return cfg.weight * jnp.mean(excess**2, axis=-1)


def mse(predictions: jnp.ndarray, targets: jnp.ndarray) -> jnp.ndarray:
    """Per-example mean squared error over the action dimensions: `[B, A]` → `[B]`."""
    return jnp.mean(optax.l2_loss(predictions, targets) * 2.0, axis=-1)
