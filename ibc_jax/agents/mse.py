"""Explicit BC agent: an MLP from observation to action, trained with MSE on normalised actions.

Same interface as `IBCAgent`: `init`, `train_step`, `act` are pure functions of an `AgentState`.
Actions are standardised (mean / std) for the regression and the prediction is clipped to the
data's action range (± the sampling buffer), then to the environment's bounds.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from ibc_jax import losses
from ibc_jax.agents.common import (
    AgentState,
    OptimizerConfig,
    as_batch,
    check_batch,
    gradient_step,
    init_state,
)
from ibc_jax.networks import MSEMLP, NetworkConfig
from ibc_jax.normalizers import Normalization


@dataclasses.dataclass(frozen=True)
class MSEConfig:
    """Defaults are the original particle MSE configuration (256 × 2, dropout 0.1)."""

    network: NetworkConfig = NetworkConfig(dropout_rate=0.1)
    optimizer: OptimizerConfig = OptimizerConfig()


@dataclasses.dataclass(frozen=True)
class MSEAgent:
    config: MSEConfig
    obs_dim: int
    act_dim: int

    @property
    def network(self) -> MSEMLP:
        return MSEMLP(act_dim=self.act_dim, config=self.config.network)

    @property
    def action_norm(self) -> str:
        """The action normaliser to fit (`normalizers.fit_normalization`): mean / std, the
        regression's target scale."""
        return "standard"

    @property
    def tx(self) -> optax.GradientTransformation:
        return self.config.optimizer.make()

    def init(self, key: jax.Array, normalization: Normalization,
             num_examples: int | None = None) -> AgentState:
        """A step-0 state (`num_examples` is accepted so both agents share one signature)."""
        del num_examples
        variables = self.network.init(key, jnp.zeros((1, self.obs_dim)), train=False)
        return init_state(variables, self.tx, normalization,
                          ema=self.config.optimizer.ema_decay > 0)

    def predict(self, variables, obs_n, train=False, rng=None):
        """Normalised `obs [B, D]` → `(normalised actions [B, A], batch_stats)`."""
        mutable = ["batch_stats"] if (train and "batch_stats" in variables) else False
        out = self.network.apply(
            variables, obs_n, train=train, rngs={"dropout": rng} if train else None, mutable=mutable
        )
        pred, updates = out if mutable else (out, {})
        return pred, updates.get("batch_stats", variables.get("batch_stats", {}))

    def loss(self, params, state: AgentState, batch: dict, key: jax.Array):
        check_batch(batch, self.obs_dim, self.act_dim)
        norm = state.normalization
        variables = {**state.variables(), "params": params}
        pred, batch_stats = self.predict(
            variables, norm.obs.normalize(batch["observation"]), train=True, rng=key
        )
        loss = jnp.mean(losses.mse(pred, norm.act.normalize(batch["action"])))
        return loss, ({"loss": loss, "mse": loss}, {"batch_stats": batch_stats})

    def train_step(self, state: AgentState, batch: dict, key: jax.Array):
        return gradient_step(self.loss, self.config.optimizer, state, batch, key)

    def act(self, state: AgentState, obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        """Deterministic policy: `obs [B, obs_dim]` or `[obs_dim]` → actions in env units.

        `key` is accepted (and unused) so both agents share one policy signature.
        """
        del key
        obs, single = as_batch(obs, self.obs_dim)
        norm = state.normalization
        pred, _ = self.predict(state.variables(), norm.obs.normalize(obs))
        action = norm.env_bounds.clip(norm.act.denormalize(norm.bounds.clip(pred)))
        return action[0] if single else action
