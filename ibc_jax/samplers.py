"""Action samplers for energy models: uniform, Langevin MCMC and derivative-free optimisation (DFO).

An *energy function* here is `energy_fn(obs [obs_dim], actions [N, act_dim]) -> energies [N]`
for one observation; lower is better. Every sampler is written for one observation and
`jax.vmap`-ed over the batch by the `*_batch` helpers, so `obs [B, obs_dim]` and
`actions [B, N, act_dim]`. Loops over iterations are `lax.scan`, so a sampler jits into one loop
whatever its number of iterations. Actions live in normalised units, inside `bounds`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ibc_jax.errors import UserError
from ibc_jax.normalizers import Bounds

EnergyFn = Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray]
NOISE_FORMS = ("original", "textbook")
MAX_ITERATIONS = 1 << 20  # sampler iterations: one key each is allocated up front (lax.scan)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


@dataclasses.dataclass(frozen=True)
class LangevinConfig:
    """Langevin MCMC as in the original IBC (`ibc/agents/mcmc.py`).

    One step: `d = grad_scale * dE/da + noise_scale * N(0, 1)`, `delta = stepsize * d`, clipped per
    dimension to `± delta_action_clip * (high - low) / 2`, then `a = clip(a - delta, low, high)`.
    With `noise_form="textbook"` the noise is `sqrt(2 * stepsize * grad_scale)` instead of
    `stepsize`-scaled, i.e. unadjusted Langevin with step `stepsize * grad_scale`.
    The step size follows a polynomial schedule from `stepsize_init` to `stepsize_final`.
    `optimize_again` runs a second chain from the first one's output (inference only).
    """

    num_iterations: int = 100
    noise_scale: float = 1.0
    grad_scale: float = 0.5
    stepsize_init: float = 1e-1
    stepsize_final: float = 1e-5
    stepsize_power: float = 2.0
    delta_action_clip: float = 0.1
    noise_form: str = "original"
    optimize_again: bool = False
    again_num_iterations: int | None = None
    again_noise_scale: float = 1.0
    again_stepsize_init: float = 1e-5
    again_stepsize_final: float = 1e-5

    def __post_init__(self):
        if not 1 <= self.num_iterations <= MAX_ITERATIONS:
            raise UserError(f"langevin.num_iterations must be in [1, {MAX_ITERATIONS}], got "
                            f"{self.num_iterations}")
        if self.again_num_iterations is not None and not (
                1 <= self.again_num_iterations <= MAX_ITERATIONS):
            raise UserError(f"langevin.again_num_iterations must be in [1, {MAX_ITERATIONS}], "
                            f"got {self.again_num_iterations}")
        if self.noise_form not in NOISE_FORMS:
            raise UserError(f"langevin.noise_form must be one of {NOISE_FORMS}, got {self.noise_form!r}")
        for name in ("stepsize_init", "stepsize_final", "delta_action_clip",
                     "again_stepsize_init", "again_stepsize_final"):
            if not (_finite(getattr(self, name)) and getattr(self, name) > 0):
                raise UserError(f"langevin.{name} must be a finite number > 0, got "
                                f"{getattr(self, name)}")
        for name in ("noise_scale", "again_noise_scale", "grad_scale", "stepsize_power"):
            if not (_finite(getattr(self, name)) and getattr(self, name) >= 0):
                raise UserError(f"langevin.{name} must be a finite number >= 0, got "
                                f"{getattr(self, name)}")

    def second_pass(self) -> LangevinConfig:
        """The configuration of the 'optimize again' chain."""
        return dataclasses.replace(
            self,
            num_iterations=self.again_num_iterations or self.num_iterations,
            noise_scale=self.again_noise_scale,
            stepsize_init=self.again_stepsize_init,
            stepsize_final=self.again_stepsize_final,
            optimize_again=False,
        )


@dataclasses.dataclass(frozen=True)
class DFOConfig:
    """Iterative DFO: resample ∝ softmax(-E / temperature), add N(0, std²), shrink std, clip."""

    num_iterations: int = 3
    noise_scale: float = 0.33
    noise_shrink: float = 0.5
    temperature: float = 1.0

    def __post_init__(self):
        if not 1 <= self.num_iterations <= MAX_ITERATIONS:
            raise UserError(f"dfo.num_iterations must be in [1, {MAX_ITERATIONS}], got "
                            f"{self.num_iterations}")
        if not (_finite(self.temperature) and self.temperature > 0):
            raise UserError(f"dfo.temperature must be a finite number > 0, got "
                            f"{self.temperature}")
        if not (_finite(self.noise_scale) and self.noise_scale >= 0):
            raise UserError(f"dfo.noise_scale must be a finite number >= 0, got "
                            f"{self.noise_scale}")
        if not 0 < self.noise_shrink <= 1:
            raise UserError(f"dfo.noise_shrink must be in (0, 1], got {self.noise_shrink}")


def polynomial_stepsize(i: jnp.ndarray, num_steps: int, init: float, final: float, power: float):
    """`(init - final) * (1 - i / (num_steps - 1)) ** power + final`; `init` for a 1-step chain."""
    frac = jnp.asarray(i, jnp.float32) / max(num_steps - 1, 1)
    return (init - final) * (1.0 - frac) ** power + final


def uniform(key: jax.Array, bounds: Bounds, shape: tuple[int, ...]) -> jnp.ndarray:
    """Samples `[*shape, act_dim]` uniformly in `bounds`."""
    return jax.random.uniform(
        key, (*shape, bounds.low.shape[-1]), minval=bounds.low, maxval=bounds.high
    )


def langevin_step(
    actions: jnp.ndarray,
    grad: jnp.ndarray,
    noise: jnp.ndarray,
    stepsize: jnp.ndarray,
    bounds: Bounds,
    cfg: LangevinConfig,
    noise_scale: float,
) -> jnp.ndarray:
    """One update of `actions [N, A]` given `grad = dE/da [N, A]` and standard normal `noise`."""
    if cfg.noise_form == "original":
        delta = stepsize * (cfg.grad_scale * grad + noise_scale * noise)
    else:
        delta = stepsize * cfg.grad_scale * grad + jnp.sqrt(2.0 * stepsize * cfg.grad_scale) * (
            noise_scale * noise
        )
    max_delta = cfg.delta_action_clip * 0.5 * (bounds.high - bounds.low)
    delta = jnp.clip(delta, -max_delta, max_delta)
    return bounds.clip(actions - delta)


def _langevin_chain(energy_fn, obs, actions, key, bounds, cfg: LangevinConfig, return_chain: bool):
    grad_fn = jax.grad(lambda a: jnp.sum(energy_fn(obs, a)))
    n = cfg.num_iterations

    def body(a, inputs):
        i, k = inputs
        step = polynomial_stepsize(i, n, cfg.stepsize_init, cfg.stepsize_final, cfg.stepsize_power)
        noise = jax.random.normal(k, a.shape, a.dtype)
        a = langevin_step(a, grad_fn(a), noise, step, bounds, cfg, cfg.noise_scale)
        return a, (a if return_chain else None)

    final, chain = jax.lax.scan(body, actions, (jnp.arange(n), jax.random.split(key, n)))
    return final, chain


def langevin(
    energy_fn: EnergyFn,
    obs: jnp.ndarray,
    init_actions: jnp.ndarray,
    key: jax.Array,
    bounds: Bounds,
    cfg: LangevinConfig,
    return_chain: bool = False,
):
    """Langevin MCMC for one observation `obs [obs_dim]` from `init_actions [N, A]`.

    Returns `(actions [N, A], energies [N])`, plus the chain `[T, N, A]` (every iterate, the
    second pass appended when `optimize_again`) when `return_chain`.
    """
    key, again_key = jax.random.split(key)
    actions, chain = _langevin_chain(energy_fn, obs, init_actions, key, bounds, cfg, return_chain)
    if cfg.optimize_again:
        actions, chain2 = _langevin_chain(
            energy_fn, obs, actions, again_key, bounds, cfg.second_pass(), return_chain
        )
        if return_chain:
            chain = jnp.concatenate([chain, chain2], axis=0)
    energies = energy_fn(obs, actions)
    if return_chain:
        return actions, energies, chain
    return actions, energies


def resample_indices(key: jax.Array, logits: jnp.ndarray, num: int) -> jnp.ndarray:
    """`num` indices drawn i.i.d. from softmax(`logits [N]`) (multinomial resampling).

    Inverse-CDF sampling: O(N log N) time and O(N) memory, where `jax.random.categorical` with
    `shape=(num,)` draws a `[num, N]` Gumbel array, which dominates DFO with thousands of samples.
    """
    p = jax.nn.softmax(logits)
    cdf = jnp.cumsum(p)
    u = jax.random.uniform(key, (num,), cdf.dtype) * cdf[-1]
    return jnp.minimum(jnp.searchsorted(cdf, u, side="right"), logits.shape[0] - 1)


def dfo(
    energy_fn: EnergyFn,
    obs: jnp.ndarray,
    init_actions: jnp.ndarray,
    key: jax.Array,
    bounds: Bounds,
    cfg: DFOConfig,
):
    """Iterative DFO for one observation from `init_actions [N, A]`.

    Returns `(actions [N, A], energies [N])`, the last population and its energies.
    """
    n = init_actions.shape[0]

    def body(carry, k):
        a, std = carry
        k_idx, k_noise = jax.random.split(k)
        idx = resample_indices(k_idx, -energy_fn(obs, a) / cfg.temperature, n)
        a = bounds.clip(a[idx] + std * jax.random.normal(k_noise, a.shape, a.dtype))
        return (a, std * cfg.noise_shrink), None

    (actions, _), _ = jax.lax.scan(
        body, (init_actions, jnp.float32(cfg.noise_scale)), jax.random.split(key, cfg.num_iterations)
    )
    return actions, energy_fn(obs, actions)


def _batch(sampler):
    def batched(energy_fn, obs, init_actions, key, bounds, cfg, **kwargs):
        keys = jax.random.split(key, obs.shape[0])
        return jax.vmap(
            lambda o, a, k: sampler(energy_fn, o, a, k, bounds, cfg, **kwargs)
        )(obs, init_actions, keys)

    batched.__doc__ = f"`{sampler.__name__}` vmapped over `obs [B, D]`, `init_actions [B, N, A]`."
    return batched


langevin_batch = _batch(langevin)
dfo_batch = _batch(dfo)


def best_sample(actions: jnp.ndarray, energies: jnp.ndarray) -> jnp.ndarray:
    """The lowest-energy action: `actions [..., N, A]`, `energies [..., N]` → `[..., A]`."""
    idx = jnp.argmin(energies, axis=-1)
    return jnp.take_along_axis(actions, idx[..., None, None], axis=-2)[..., 0, :]


def best_samples(actions: jnp.ndarray, energies: jnp.ndarray, m: int
                 ) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The `m` lowest-energy actions, lowest first, and their energies: `actions [..., N, A]`,
    `energies [..., N]` → `([..., m, A], [..., m])` (averaged: the `inference.average` action)."""
    neg, idx = jax.lax.top_k(-energies, m)
    return jnp.take_along_axis(actions, idx[..., None], axis=-2), -neg
