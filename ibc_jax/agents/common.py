"""What both agents share: the optimiser of the original IBC and the agent state pytree."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from ibc_jax.errors import UserError
from ibc_jax.normalizers import Normalization


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """Adam with `lr * decay_rate ** (step / decay_steps)` (not staircase), as the original.

    `ema_decay`: when > 0, the state also keeps an exponential moving average of the parameters
    (Polyak averaging), and acting uses the average; its decay warms up as
    `min(ema_decay, (1 + step) / (10 + step))` (TF's `ExponentialMovingAverage` with
    `num_updates`). 0 (the original): no average.
    """

    learning_rate: float = 1e-3
    decay_rate: float = 0.99
    decay_steps: int = 100
    ema_decay: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise UserError(f"optimizer.learning_rate must be a finite number > 0, got "
                            f"{self.learning_rate}")
        if not 0 <= self.ema_decay < 1:
            raise UserError(f"optimizer.ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.decay_steps < 1 or not 0 < self.decay_rate <= 1:
            raise UserError(
                f"optimizer.decay_steps must be >= 1 and decay_rate in (0, 1], "
                f"got {self.decay_steps}, {self.decay_rate}"
            )

    def schedule(self) -> optax.Schedule:
        return optax.exponential_decay(self.learning_rate, self.decay_steps, self.decay_rate)

    def make(self) -> optax.GradientTransformation:
        return optax.adam(self.schedule())


class AgentState(struct.PyTreeNode):
    """Everything that changes during training; a pytree, so it jits, shards and checkpoints.

    `step`: optimiser steps taken (int32 scalar); `params`, `batch_stats`: flax collections
    (`batch_stats` is `{}` without batch norm); `opt_state`: optax state; `normalization`:
    the data normalisers and sampling bounds fitted on the training set; `sampler_state`: what a
    sampler carries between steps (`{}`, or IBC's persistent chains `{"chains": [N, C, A]}`,
    one row per training example, in normalised action units); `ema_params`: the moving average
    of `params` (`{}` unless `optimizer.ema_decay` > 0).
    """

    step: jnp.ndarray
    params: Any
    batch_stats: Any
    opt_state: Any
    normalization: Normalization
    sampler_state: Any = struct.field(default_factory=dict)
    ema_params: Any = struct.field(default_factory=dict)

    def variables(self) -> dict:
        """The variables acting uses: the parameters' moving average when the state keeps one
        (training losses replace `params` with the ones being differentiated)."""
        params = self.ema_params if self.ema_params else self.params
        if self.batch_stats:
            return {"params": params, "batch_stats": self.batch_stats}
        return {"params": params}


def init_state(variables: dict, tx: optax.GradientTransformation, normalization,
               sampler_state: dict | None = None, ema: bool = False) -> AgentState:
    """A step-0 `AgentState` from freshly initialised flax `variables` (`ema`: keep a moving
    average of the parameters, starting at them)."""
    params = variables["params"]
    return AgentState(
        ema_params=jax.tree_util.tree_map(jnp.copy, params) if ema else {},
        step=jnp.zeros((), jnp.int32),
        params=params,
        batch_stats=variables.get("batch_stats", {}),
        opt_state=tx.init(params),
        normalization=normalization,
        sampler_state=sampler_state or {},
    )


def gradient_step(loss_fn, optimizer: OptimizerConfig, state: AgentState, batch: dict, key):
    """One optimiser step on `loss_fn(params, state, batch, key) -> (loss, (metrics, updates))`,
    `updates` the non-parameter state fields the loss changed (`batch_stats`, `sampler_state`)."""
    grads, (metrics, updates) = jax.grad(loss_fn, has_aux=True)(state.params, state, batch, key)
    metrics["grad_norm"] = optax.global_norm(grads)
    metrics["learning_rate"] = optimizer.schedule()(state.step)
    param_updates, opt_state = optimizer.make().update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, param_updates)
    ema_params = state.ema_params
    if ema_params:
        step = state.step.astype(jnp.float32)
        decay = jnp.minimum(optimizer.ema_decay, (1.0 + step) / (10.0 + step))
        ema_params = jax.tree_util.tree_map(lambda e, p: decay * e + (1.0 - decay) * p,
                                            ema_params, params)
    return state.replace(
        step=state.step + 1,
        params=params,
        opt_state=opt_state,
        ema_params=ema_params,
        **updates,
    ), metrics


def as_batch(obs: jnp.ndarray, obs_dim: int) -> tuple[jnp.ndarray, bool]:
    """Accepts `[obs_dim]` or `[B, obs_dim]`; returns `[B, obs_dim]` and whether it was single."""
    if obs.shape[-1] != obs_dim:
        raise ValueError(f"observation has last dimension {obs.shape[-1]}, the agent expects {obs_dim}")
    if obs.ndim == 1:
        return obs[None], True
    return obs, False


def check_batch(batch: dict, obs_dim: int, act_dim: int) -> None:
    """Shape checks at trace time, naming the field that is off."""
    for field, dim in (("observation", obs_dim), ("action", act_dim)):
        if field not in batch:
            raise KeyError(f"batch has no field {field!r} (fields: {sorted(batch)})")
        if batch[field].ndim != 2 or batch[field].shape[-1] != dim:
            raise ValueError(f"batch[{field!r}] has shape {batch[field].shape}, expected [B, {dim}]")
    if batch["observation"].shape[0] != batch["action"].shape[0]:
        raise ValueError("batch['observation'] and batch['action'] differ in batch size")
