"""Implicit BC agent: an energy MLP trained with InfoNCE against sampled counter-examples.

`IBCAgent(config, obs_dim, act_dim)` is a frozen (hashable) description; its methods are pure
functions of an `AgentState`, so `jax.jit(agent.train_step)` and `jax.jit(agent.act)` work as is.
Batches are `{"observation": [B, obs_dim], "action": [B, act_dim]}` in environment units.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from ibc_jax import losses, samplers
from ibc_jax.agents.common import (
    AgentState,
    NetworkConfig,
    OptimizerConfig,
    as_batch,
    check_batch,
    gradient_step,
    init_state,
)
from ibc_jax.errors import UserError
from ibc_jax.networks import EnergyMLP
from ibc_jax.normalizers import Normalization

SAMPLERS = ("langevin", "dfo", "uniform")


@dataclasses.dataclass(frozen=True)
class InferenceConfig:
    """Policy sampling: `num_action_samples` uniform draws refined by `sampler`, best one taken.

    `langevin` / `dfo` default to the training sampler's configuration when left `None`.
    """

    num_action_samples: int = 512
    sampler: str = "langevin"
    langevin: samplers.LangevinConfig | None = None
    dfo: samplers.DFOConfig | None = None

    def __post_init__(self):
        if self.num_action_samples < 1:
            raise UserError(f"inference.num_action_samples must be >= 1, got {self.num_action_samples}")
        if self.sampler not in SAMPLERS:
            raise UserError(f"inference.sampler must be one of {SAMPLERS}, got {self.sampler!r}")


@dataclasses.dataclass(frozen=True)
class IBCConfig:
    """Defaults are the original particle configuration (IBC Langevin, 256 × 2)."""

    network: NetworkConfig = NetworkConfig()
    num_counter_examples: int = 8
    fraction_langevin: float = 1.0
    fraction_dfo: float = 0.0
    langevin: samplers.LangevinConfig = samplers.LangevinConfig()
    dfo: samplers.DFOConfig = samplers.DFOConfig()
    temperature: float = 1.0
    gradient_penalty: losses.GradientPenaltyConfig | None = losses.GradientPenaltyConfig()
    optimizer: OptimizerConfig = OptimizerConfig()
    inference: InferenceConfig = InferenceConfig()

    def __post_init__(self):
        if self.num_counter_examples < 1:
            raise UserError(f"ibc.num_counter_examples must be >= 1, got {self.num_counter_examples}")
        for name in ("fraction_langevin", "fraction_dfo"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"ibc.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.fraction_langevin + self.fraction_dfo > 1.0 + 1e-9:
            raise UserError(
                "ibc.fraction_langevin + ibc.fraction_dfo must be <= 1, got "
                f"{self.fraction_langevin} + {self.fraction_dfo}"
            )
        if self.temperature <= 0:
            raise UserError(f"ibc.temperature must be positive, got {self.temperature}")

    def counter_example_split(self) -> tuple[int, int, int]:
        """(number refined by Langevin, by DFO, left uniform)."""
        n = self.num_counter_examples
        n_langevin = int(round(self.fraction_langevin * n))
        n_dfo = min(int(round(self.fraction_dfo * n)), n - n_langevin)
        return n_langevin, n_dfo, n - n_langevin - n_dfo


@dataclasses.dataclass(frozen=True)
class IBCAgent:
    config: IBCConfig
    obs_dim: int
    act_dim: int

    @property
    def network(self) -> EnergyMLP:
        return EnergyMLP(**dataclasses.asdict(self.config.network))

    @property
    def tx(self) -> optax.GradientTransformation:
        return self.config.optimizer.make()

    # -- model -------------------------------------------------------------------------------
    def init(self, key: jax.Array, normalization: Normalization) -> AgentState:
        variables = self.network.init(
            key, jnp.zeros((1, self.obs_dim)), jnp.zeros((1, self.act_dim)), train=False
        )
        return init_state(variables, self.tx, normalization)

    def energies(self, variables, obs, actions, train=False, rng=None):
        """`obs [B, D]`, `actions [B, M, A]` (normalised) → `(energies [B, M], batch_stats)`."""
        b, m, _ = actions.shape
        obs_rep = jnp.broadcast_to(obs[:, None, :], (b, m, obs.shape[-1])).reshape(b * m, -1)
        flat = actions.reshape(b * m, -1)
        mutable = ["batch_stats"] if (train and "batch_stats" in variables) else False
        out = self.network.apply(
            variables, obs_rep, flat, train=train, rngs={"dropout": rng} if train else None,
            mutable=mutable,
        )
        energies, updates = out if mutable else (out, {})
        return energies.reshape(b, m), updates.get("batch_stats", variables.get("batch_stats", {}))

    def energy_fn(self, variables):
        """The per-observation energy the samplers take: `(obs [D], actions [N, A]) -> [N]`."""
        return lambda obs, actions: self.energies(variables, obs[None], actions[None])[0][0]

    # -- counter-examples and loss ---------------------------------------------------------------
    def counter_examples(self, variables, normalization, obs, key):
        """`obs [B, D]` (normalised) → stop-gradient counter-examples `[B, N, A]`."""
        cfg = self.config
        bounds = normalization.bounds
        k_uniform, k_langevin, k_dfo = jax.random.split(key, 3)
        n_langevin, n_dfo, n_uniform = cfg.counter_example_split()
        init = samplers.uniform(k_uniform, bounds, (obs.shape[0], cfg.num_counter_examples))
        energy_fn = self.energy_fn(jax.lax.stop_gradient(variables))
        parts = []
        if n_langevin:
            parts.append(samplers.langevin_batch(
                energy_fn, obs, init[:, :n_langevin], k_langevin, bounds, cfg.langevin)[0])
        if n_dfo:
            parts.append(samplers.dfo_batch(
                energy_fn, obs, init[:, n_langevin:n_langevin + n_dfo], k_dfo, bounds, cfg.dfo)[0])
        if n_uniform:
            parts.append(init[:, n_langevin + n_dfo:])
        return jax.lax.stop_gradient(jnp.concatenate(parts, axis=1))

    def loss(self, params, state: AgentState, batch: dict, key: jax.Array):
        """Mean InfoNCE (+ gradient penalty) over the batch; returns `(loss, (metrics, stats))`."""
        check_batch(batch, self.obs_dim, self.act_dim)
        norm = state.normalization
        obs = norm.obs.normalize(batch["observation"])
        expert = norm.act.normalize(batch["action"])
        k_counter, k_dropout = jax.random.split(key)
        variables = {**state.variables(), "params": params}
        counter = self.counter_examples(variables, norm, obs, k_counter)
        candidates = jnp.concatenate([counter, expert[:, None, :]], axis=1)  # true action last
        energies, batch_stats = self.energies(variables, obs, candidates, train=True, rng=k_dropout)
        nce = losses.info_nce(energies, self.config.temperature)
        total = nce
        metrics = {
            "info_nce": jnp.mean(nce),
            "energy_expert": jnp.mean(energies[:, -1]),
            "energy_counter": jnp.mean(energies[:, :-1]),
            "expert_is_best": jnp.mean(jnp.argmin(energies, axis=-1) == energies.shape[1] - 1),
        }
        gp_cfg = self.config.gradient_penalty
        if gp_cfg is not None:
            train_energy = lambda o, a: self.energies(variables, o, a, train=True, rng=k_dropout)[0]
            penalty = losses.gradient_penalty(
                train_energy, obs, jax.lax.stop_gradient(candidates), gp_cfg
            )
            total = total + penalty
            metrics["grad_penalty"] = jnp.mean(penalty)
        loss = jnp.mean(total)
        metrics["loss"] = loss
        return loss, (metrics, batch_stats)

    def train_step(self, state: AgentState, batch: dict, key: jax.Array):
        """One Adam step on `batch`; returns `(new_state, metrics)`."""
        return gradient_step(self.loss, self.config.optimizer, state, batch, key)

    # -- policy --------------------------------------------------------------------------------
    def act(self, state: AgentState, obs: jnp.ndarray, key: jax.Array) -> jnp.ndarray:
        """Greedy implicit policy: `obs [B, obs_dim]` or `[obs_dim]` → actions in env units."""
        obs, single = as_batch(obs, self.obs_dim)
        cfg, inf = self.config, self.config.inference
        norm = state.normalization
        obs_n = norm.obs.normalize(obs)
        k_init, k_refine = jax.random.split(key)
        init = samplers.uniform(k_init, norm.bounds, (obs.shape[0], inf.num_action_samples))
        energy_fn = self.energy_fn(state.variables())
        if inf.sampler == "langevin":
            actions, energies = samplers.langevin_batch(
                energy_fn, obs_n, init, k_refine, norm.bounds, inf.langevin or cfg.langevin)
        elif inf.sampler == "dfo":
            actions, energies = samplers.dfo_batch(
                energy_fn, obs_n, init, k_refine, norm.bounds, inf.dfo or cfg.dfo)
        else:
            actions, energies = init, jax.vmap(energy_fn)(obs_n, init)
        action = norm.env_bounds.clip(norm.act.denormalize(samplers.best_sample(actions, energies)))
        return action[0] if single else action
