"""Implicit BC agent: an energy MLP trained with InfoNCE against sampled counter-examples.

`IBCAgent(config, obs_dim, act_dim)` is a frozen (hashable) description; its methods are pure
functions of an `AgentState`, so `jax.jit(agent.train_step)` and `jax.jit(agent.act)` work as is.
Batches are `{"observation": [B, obs_dim], "action": [B, act_dim]}` in environment units.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import optax

from ibc_jax import losses, samplers
from ibc_jax.agents.common import (
    AgentState,
    OptimizerConfig,
    as_batch,
    check_batch,
    gradient_step,
    init_state,
)
from ibc_jax.errors import UserError
from ibc_jax.networks import EnergyMLP, NetworkConfig
from ibc_jax.normalizers import Normalization

SAMPLERS = ("langevin", "dfo", "uniform")
# Sample counts beyond these would allocate more than a machine holds (each sample is a forward
# pass of the energy network per observation): far above any useful value, refused as mistakes.
MAX_SAMPLES = 1 << 16
MAX_COUNTER_EXAMPLES = 4096


@dataclasses.dataclass(frozen=True)
class WarmStartConfig:
    """Closed-loop inference started from the previous action (Langevin only).

    With a previous action `a⁻` in the policy's carry, `num_warm_samples` chains start at
    `a⁻ + N(0, std²)` (normalised units) and `num_uniform_samples` uniformly, and all run
    `num_iterations` Langevin iterations (instead of the cold `num_action_samples` ×
    `inference.langevin.num_iterations`); the step size follows `stepsize_init → final`.
    """

    num_warm_samples: int = 64
    num_uniform_samples: int = 64
    std: float = 0.05
    num_iterations: int = 10
    stepsize_init: float = 1e-2
    stepsize_final: float = 1e-5

    def __post_init__(self):
        if self.num_warm_samples < 1 or self.num_uniform_samples < 0 or self.num_iterations < 1:
            raise UserError("inference.warm_start needs num_warm_samples >= 1, "
                            "num_uniform_samples >= 0 and num_iterations >= 1, got "
                            f"{self.num_warm_samples}, {self.num_uniform_samples}, "
                            f"{self.num_iterations}")
        for name in ("num_warm_samples", "num_uniform_samples"):
            if getattr(self, name) > MAX_SAMPLES:
                raise UserError(f"inference.warm_start.{name} must be <= {MAX_SAMPLES}, got "
                                f"{getattr(self, name)}")
        if self.num_iterations > samplers.MAX_ITERATIONS:
            raise UserError(f"inference.warm_start.num_iterations must be <= "
                            f"{samplers.MAX_ITERATIONS}, got {self.num_iterations}")
        if not self.std >= 0:
            raise UserError(f"inference.warm_start.std must be >= 0, got {self.std}")


@dataclasses.dataclass(frozen=True)
class InferenceConfig:
    """Policy sampling: `num_action_samples` uniform draws refined by `sampler`, best one taken.

    `langevin` / `dfo` default to the training sampler's configuration when left `None`.
    `warm_start`: how closed-loop steps after the first reuse the previous action (None: cold).
    `coherence`: with a previous action, the chosen sample minimises
    `energy + coherence * mean((a - previous)²)` (normalised units) instead of the energy alone
    — the backward coherence of Bidirectional Decoding (Liu et al. 2024, arXiv 2408.17355): among
    near-equal modes, keep the one the last plan committed to. 0: the lowest energy (original).
    `average`: the action is the mean of the `average` lowest-(penalised-)energy final samples
    instead of the single lowest (1, the original): with the samples drawn near the energy's
    modes, their mean estimates the policy's conditional mean where the modes differ only in
    timing (a squared-error optimum), and is steadier from one re-plan to the next.
    `average_temperature` T: 0 weighs the m samples equally; T > 0 by softmax(−E / T) (the
    energy model's own probabilities at T = 1, over the m samples), so a sharp minimum decides
    alone and a flat one is averaged.
    `sample_temperature` T > 0 (with `average` = 1): a stochastic policy — the action is one of
    the final samples drawn with probability softmax(−E / T), so each mode is taken about as
    often as the energy model gives it (at T = 1) instead of always the deepest one; 0: the
    lowest energy (the original).
    `refine_iterations` k > 0: the chosen sample(s) then descend the energy for k noise-free
    steps of the inference Langevin schedule — a stochastic draw picks a mode, the descent
    lands on its centre instead of wherever in its basin the candidate fell; 0: as chosen.
    """

    num_action_samples: int = 512
    sampler: str = "langevin"
    langevin: samplers.LangevinConfig | None = None
    dfo: samplers.DFOConfig | None = None
    warm_start: WarmStartConfig | None = None
    coherence: float = 0.0
    average: int = 1
    average_temperature: float = 0.0
    sample_temperature: float = 0.0
    refine_iterations: int = 0

    def __post_init__(self):
        if not 1 <= self.num_action_samples <= MAX_SAMPLES:
            raise UserError(f"inference.num_action_samples must be in [1, {MAX_SAMPLES}], got "
                            f"{self.num_action_samples}")
        if self.sampler not in SAMPLERS:
            raise UserError(f"inference.sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if not (math.isfinite(self.coherence) and self.coherence >= 0):
            raise UserError(f"inference.coherence must be >= 0, got {self.coherence}")
        if not 1 <= self.average <= self.num_action_samples:
            raise UserError(f"inference.average must be in [1, num_action_samples = "
                            f"{self.num_action_samples}], got {self.average}")
        if not (math.isfinite(self.average_temperature) and self.average_temperature >= 0):
            raise UserError(f"inference.average_temperature must be >= 0, got "
                            f"{self.average_temperature}")
        if not (math.isfinite(self.sample_temperature) and self.sample_temperature >= 0):
            raise UserError(f"inference.sample_temperature must be >= 0, got "
                            f"{self.sample_temperature}")
        if self.sample_temperature > 0 and self.average > 1:
            raise UserError("inference.sample_temperature (draw one sample) and "
                            f"inference.average = {self.average} (average the best) exclude "
                            "each other: set one")
        if not 0 <= self.refine_iterations <= samplers.MAX_ITERATIONS:
            raise UserError(f"inference.refine_iterations must be in [0, "
                            f"{samplers.MAX_ITERATIONS}], got {self.refine_iterations}")
        if self.warm_start is not None and self.sampler != "langevin":
            raise UserError("inference.warm_start needs inference.sampler='langevin', got "
                            f"{self.sampler!r}")


@dataclasses.dataclass(frozen=True)
class ChainConfig:
    """Where the Langevin counter-example chains of a training step start.

    By default every chain starts uniform in the sampling bounds (the original). `persistent`:
    each training example keeps its chains in `AgentState.sampler_state["chains"]`; a step
    continues them for `langevin.num_iterations` (short-run, persistent contrastive divergence,
    Du & Mordatch 2019), restarting a `restart_fraction` of them from uniform so the buffer keeps
    exploring. `fraction_near_expert`: that share of the chains starts at the expert action
    plus `N(0, near_expert_std²)` (normalised units) instead.
    """

    persistent: bool = False
    restart_fraction: float = 0.05
    fraction_near_expert: float = 0.0
    near_expert_std: float = 0.1

    def __post_init__(self):
        for name in ("restart_fraction", "fraction_near_expert"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"chains.{name} must be in [0, 1], got {getattr(self, name)}")
        if not (math.isfinite(self.near_expert_std) and self.near_expert_std >= 0):
            raise UserError(f"chains.near_expert_std must be >= 0, got {self.near_expert_std}")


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
    chains: ChainConfig = ChainConfig()

    def __post_init__(self):
        if not 1 <= self.num_counter_examples <= MAX_COUNTER_EXAMPLES:
            raise UserError(f"ibc.num_counter_examples must be in [1, {MAX_COUNTER_EXAMPLES}], "
                            f"got {self.num_counter_examples}")
        for name in ("fraction_langevin", "fraction_dfo"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"ibc.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.fraction_langevin + self.fraction_dfo > 1.0 + 1e-9:
            raise UserError(
                "ibc.fraction_langevin + ibc.fraction_dfo must be <= 1, got "
                f"{self.fraction_langevin} + {self.fraction_dfo}"
            )
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise UserError(f"ibc.temperature must be a finite number > 0, got {self.temperature}")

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
        return EnergyMLP(self.config.network)

    @property
    def action_norm(self) -> str:
        """The action normaliser to fit (`normalizers.fit_normalization`): min/max to [-1, 1],
        the box the counter-examples are sampled in."""
        return "minmax"

    @property
    def tx(self) -> optax.GradientTransformation:
        return self.config.optimizer.make()

    # -- model -------------------------------------------------------------------------------
    def init(self, key: jax.Array, normalization: Normalization,
             num_examples: int | None = None) -> AgentState:
        """A step-0 state; persistent chains (`config.chains.persistent`) need the training set's
        `num_examples` and start uniform in the sampling bounds."""
        k_net, k_chains = jax.random.split(key)
        variables = self.network.init(
            k_net, jnp.zeros((1, self.obs_dim)), jnp.zeros((1, self.act_dim)), train=False
        )
        sampler_state = {}
        if self.config.chains.persistent:
            if not num_examples:
                raise UserError("chains.persistent keeps chains per training example: pass "
                                "num_examples (the training set size) to IBCAgent.init")
            n_langevin = self.config.counter_example_split()[0]
            sampler_state = {"chains": samplers.uniform(
                k_chains, normalization.bounds, (num_examples, n_langevin))}
        return init_state(variables, self.tx, normalization, sampler_state,
                          ema=self.config.optimizer.ema_decay > 0)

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
    def counter_examples(self, variables, normalization, obs, key, expert=None, chains=None):
        """`obs [B, D]` (normalised) → `(counter-examples [B, N, A], final Langevin chains)`.

        The Langevin chains start as `config.chains` says: uniform, from `chains [B, C, A]` (the
        persistent buffer rows of the batch), and/or near `expert [B, A]` (normalised).
        Everything returned is stop-gradient.
        """
        cfg = self.config
        bounds = normalization.bounds
        k_uniform, k_langevin, k_dfo, k_restart, k_near = jax.random.split(key, 5)
        n_langevin, n_dfo, n_uniform = cfg.counter_example_split()
        init = samplers.uniform(k_uniform, bounds, (obs.shape[0], cfg.num_counter_examples))
        energy_fn = self.energy_fn(jax.lax.stop_gradient(variables))
        parts, final_chains = [], None
        if n_langevin:
            start = self.chain_starts(init[:, :n_langevin], bounds, k_restart, k_near,
                                      expert, chains)
            final_chains = samplers.langevin_batch(
                energy_fn, obs, start, k_langevin, bounds, cfg.langevin)[0]
            parts.append(final_chains)
        if n_dfo:
            parts.append(samplers.dfo_batch(
                energy_fn, obs, init[:, n_langevin:n_langevin + n_dfo], k_dfo, bounds, cfg.dfo)[0])
        if n_uniform:
            parts.append(init[:, n_langevin + n_dfo:])
        counter = jax.lax.stop_gradient(jnp.concatenate(parts, axis=1))
        return counter, jax.lax.stop_gradient(final_chains)

    def chain_starts(self, uniform_init, bounds, k_restart, k_near, expert=None, chains=None):
        """Starting points `[B, C, A]` of the training chains (see `ChainConfig`)."""
        cc = self.config.chains
        start = uniform_init
        if chains is not None:
            restart = jax.random.bernoulli(k_restart, cc.restart_fraction, chains.shape[:2])
            start = jnp.where(restart[..., None], uniform_init, chains)
        n_near = int(round(cc.fraction_near_expert * start.shape[1]))
        if n_near and expert is not None:
            shape = (start.shape[0], n_near, start.shape[2])
            near = bounds.clip(expert[:, None, :] + cc.near_expert_std *
                               jax.random.normal(k_near, shape, start.dtype))
            start = jnp.concatenate([near, start[:, n_near:]], axis=1)
        return start

    def loss(self, params, state: AgentState, batch: dict, key: jax.Array):
        """Mean InfoNCE (+ gradient penalty) over the batch; returns `(loss, (metrics, stats))`."""
        check_batch(batch, self.obs_dim, self.act_dim)
        norm = state.normalization
        obs = norm.obs.normalize(batch["observation"])
        expert = norm.act.normalize(batch["action"])
        k_counter, k_dropout = jax.random.split(key)
        variables = {**state.variables(), "params": params}
        persistent = "chains" in state.sampler_state
        if persistent and "index" not in batch:
            raise KeyError("persistent chains need batch['index'] (rows of the training set)")
        chains = state.sampler_state["chains"][batch["index"]] if persistent else None
        counter, final_chains = self.counter_examples(variables, norm, obs, k_counter, expert,
                                                      chains)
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
        updates = {"batch_stats": batch_stats}
        if persistent:
            updates["sampler_state"] = {
                "chains": state.sampler_state["chains"].at[batch["index"]].set(final_chains)}
        return loss, (metrics, updates)

    def train_step(self, state: AgentState, batch: dict, key: jax.Array):
        """One Adam step on `batch`; returns `(new_state, metrics)`."""
        return gradient_step(self.loss, self.config.optimizer, state, batch, key)

    # -- policy --------------------------------------------------------------------------------
    def act(self, state: AgentState, obs: jnp.ndarray, key: jax.Array,
            previous: jnp.ndarray | None = None, candidates: jnp.ndarray | None = None,
            candidates_valid: jnp.ndarray | None = None) -> jnp.ndarray:
        """Greedy implicit policy: `obs [B, obs_dim]` or `[obs_dim]` → actions in env units.

        `previous` (`[B, act_dim]` or `[act_dim]`, env units): the last action of a closed loop;
        with `inference.warm_start` set, the chains then start around it (see
        `WarmStartConfig`); with `inference.coherence` > 0 the choice among the final samples
        prefers those near it. Without it (or without either) this is cold inference:
        `num_action_samples` uniform draws refined by the inference sampler, lowest energy taken
        (with `inference.average` = m > 1: the mean of the m best, `best_actions`).
        `candidates` (`[B, K, act_dim]` or `[K, act_dim]`, env units; `candidates_valid`
        `[B, K]` / `[K]`, default all): actions the caller knows to be likely (e.g. where the
        faces are) scored beside the uniform draws (cold inference only).
        """
        best, weights = self.best_actions(state, obs, key, previous, candidates,
                                          candidates_valid)
        if best.shape[-2] == 1:
            return best[..., 0, :]
        return jnp.sum(weights[..., None] * best, axis=-2)

    def best_actions(self, state: AgentState, obs: jnp.ndarray, key: jax.Array,
                     previous: jnp.ndarray | None = None, candidates: jnp.ndarray | None = None,
                     candidates_valid: jnp.ndarray | None = None
                     ) -> tuple[jnp.ndarray, jnp.ndarray]:
        """The `inference.average` = m best final samples, best first, and the weights of
        their mean: `([B, m, act_dim], [B, m])` (or without `B` for one observation), env
        units, ranked by energy (+ coherence); weights uniform or softmax(−E / T)
        (`inference.average_temperature`), summing to 1. A caller that decodes actions
        non-linearly (e.g. a scaled action chunk) averages them in its own units; `act`
        averages them as they are."""
        obs, single = as_batch(obs, self.obs_dim)
        cfg, inf = self.config, self.config.inference
        norm = state.normalization
        obs_n = norm.obs.normalize(obs)
        energy_fn = self.energy_fn(state.variables())
        k_init, k_refine = jax.random.split(key)
        previous_n = None
        if previous is not None:
            previous_n = norm.act.normalize(jnp.reshape(previous, (obs.shape[0], self.act_dim)))
        if previous_n is not None and inf.warm_start is not None:
            actions, energies = self._warm_chains(energy_fn, obs_n, norm, previous_n, k_init,
                                                  k_refine)
        else:
            init = samplers.uniform(k_init, norm.bounds, (obs.shape[0], inf.num_action_samples))
            if candidates is not None:
                extra = jnp.reshape(candidates, (obs.shape[0], -1, self.act_dim))
                init = jnp.concatenate([init, norm.bounds.clip(norm.act.normalize(extra))], 1)
            if inf.sampler == "langevin":
                actions, energies = samplers.langevin_batch(
                    energy_fn, obs_n, init, k_refine, norm.bounds, inf.langevin or cfg.langevin)
            elif inf.sampler == "dfo":
                actions, energies = samplers.dfo_batch(
                    energy_fn, obs_n, init, k_refine, norm.bounds, inf.dfo or cfg.dfo)
            else:
                actions, energies = init, jax.vmap(energy_fn)(obs_n, init)
        if candidates is not None and candidates_valid is not None:
            valid = jnp.concatenate([
                jnp.ones((obs.shape[0], inf.num_action_samples), bool),
                jnp.reshape(candidates_valid, (obs.shape[0], -1)).astype(bool)], axis=1)
            energies = jnp.where(valid, energies, jnp.inf)
        if previous_n is not None and inf.coherence > 0:
            gap = jnp.mean((actions - previous_n[:, None, :]) ** 2, axis=-1)
            energies = energies + inf.coherence * gap
        if inf.sample_temperature > 0:
            pick = jax.random.categorical(jax.random.fold_in(key, 7),
                                          -energies / inf.sample_temperature, axis=-1)
            chosen = jnp.take_along_axis(actions, pick[:, None, None], axis=1)
            chosen_e = jnp.take_along_axis(energies, pick[:, None], axis=1)
        elif inf.average > 1:
            chosen, chosen_e = samplers.best_samples(actions, energies, inf.average)
        else:
            chosen = samplers.best_sample(actions, energies)[:, None, :]
            chosen_e = jnp.min(energies, axis=-1, keepdims=True)
        if inf.refine_iterations > 0:
            descent = dataclasses.replace(
                inf.langevin or cfg.langevin, num_iterations=inf.refine_iterations,
                noise_scale=0.0, optimize_again=False)
            chosen, chosen_e = samplers.langevin_batch(
                energy_fn, obs_n, chosen, jax.random.fold_in(key, 11), norm.bounds, descent)
        if inf.average_temperature > 0:
            weights = jax.nn.softmax(-chosen_e / inf.average_temperature, axis=-1)
        else:
            weights = jnp.full(chosen_e.shape, 1.0 / chosen_e.shape[-1], chosen_e.dtype)
        best = norm.env_bounds.clip(norm.act.denormalize(chosen))
        return (best[0], weights[0]) if single else (best, weights)

    def _warm_chains(self, energy_fn, obs_n, norm, previous_n, k_init, k_refine):
        """Short Langevin chains from around `previous_n [B, A]` plus a few uniform ones."""
        ws = self.config.inference.warm_start
        k_warm, k_uniform = jax.random.split(k_init)
        b = obs_n.shape[0]
        warm = norm.bounds.clip(previous_n[:, None, :] + ws.std * jax.random.normal(
            k_warm, (b, ws.num_warm_samples, self.act_dim)))
        init = jnp.concatenate(
            [warm, samplers.uniform(k_uniform, norm.bounds, (b, ws.num_uniform_samples))], axis=1)
        base = self.config.inference.langevin or self.config.langevin
        chain_cfg = dataclasses.replace(
            base, num_iterations=ws.num_iterations, stepsize_init=ws.stepsize_init,
            stepsize_final=ws.stepsize_final, optimize_again=False)
        return samplers.langevin_batch(energy_fn, obs_n, init, k_refine, norm.bounds, chain_cfg)
