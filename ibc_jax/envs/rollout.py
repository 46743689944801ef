"""Whole particle episodes as one jitted `lax.scan`, `vmap`-ed over episodes.

A *policy* here is a pair of pure functions
    `init(key, obs, history) -> carry` and `act(carry, obs, history, key) -> (action [N], carry)`
where `obs` is the current dict observation and `history [sequence_length * 4 N]` the flattened
last `sequence_length` observations, oldest first, with the first observation tiled at the
episode start (the layout the data reader produces). The oracle keeps its phase in `carry`; an
IBC agent with warm-started inference its previous action (cold inference at `init`).

Episode `i` of an evaluation with seed `s` uses `jax.random.key(s + i)`; `episode_keys` splits it
the same way the gymnasium wrapper does, so a Python loop over `gymnasium.make(...)` with
`reset(seed=s + i)` sees the same episodes (tests check the metrics are equal).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ibc_jax.envs import particle


class Policy(NamedTuple):
    init: Callable
    act: Callable


def episode_keys(key: jax.Array):
    """`(reset key, policy-init key, per-step policy key base)` of one episode."""
    k_reset, k_init, k_act = jax.random.split(key, 3)
    return k_reset, k_init, k_act


def initial_history(obs: dict, sequence_length: int) -> jnp.ndarray:
    """`[sequence_length, 4 N]`: the first observation tiled."""
    return jnp.tile(particle.flatten_obs(obs)[None], (sequence_length, 1))


def push_history(history: jnp.ndarray, obs: dict) -> jnp.ndarray:
    """Drops the oldest row of `history [S, D]` and appends `obs`."""
    return jnp.concatenate([history[1:], particle.flatten_obs(obs)[None]], axis=0)


def rollout(policy: Policy, key: jax.Array, params: particle.EnvParams, sequence_length: int = 2):
    """One episode. Returns `(episode, metrics)`:

    `episode`: {"observation": {k: [T, N]} (the observation each action was chosen from),
    "action": [T, N], "history": [T, S * 4 N]}; `metrics`: the four scalar metrics.
    """
    k_reset, k_init, k_act = episode_keys(key)
    obs, state = particle.reset(k_reset, params)
    hist = initial_history(obs, sequence_length)
    carry = policy.init(k_init, obs, hist.reshape(-1))

    def body(c, t):
        obs, state, carry, hist = c
        flat_hist = hist.reshape(-1)
        action, carry = policy.act(carry, obs, flat_hist, jax.random.fold_in(k_act, t))
        action = jnp.asarray(action, jnp.float32)
        next_obs, state, _, _, _ = particle.step(state, action, params)
        out = {"observation": obs, "action": action, "history": flat_hist}
        return (next_obs, state, carry, push_history(hist, next_obs)), out

    (_, state, _, _), episode = jax.lax.scan(
        body, (obs, state, carry, hist), jnp.arange(params.n_steps)
    )
    return episode, particle.metrics(state, params)


def rollouts(policy: Policy, seed: int, num_episodes: int, params: particle.EnvParams,
             sequence_length: int = 2):
    """`num_episodes` episodes (seeds `seed … seed + num_episodes - 1`), vmapped; not jitted."""
    seeds = seed + jnp.arange(num_episodes)
    keys = jax.vmap(jax.random.key)(seeds)
    return jax.vmap(lambda k: rollout(policy, k, params, sequence_length))(keys)


def make_evaluator(policy_fn: Callable[[object], Policy], params: particle.EnvParams,
                   num_episodes: int, seed: int, sequence_length: int = 2):
    """`evaluate(policy_state) -> {metric: mean over episodes}` jitted once.

    `policy_fn(policy_state) -> Policy` builds the policy from a pytree (e.g. an `AgentState`),
    so the same compiled function serves every evaluation during training.
    """

    @jax.jit
    def evaluate(policy_state):
        _, m = rollouts(policy_fn(policy_state), seed, num_episodes, params, sequence_length)
        return jax.tree_util.tree_map(jnp.mean, m)

    return lambda policy_state: {k: float(v) for k, v in evaluate(policy_state).items()}


def oracle_policy(multimodal: bool = False) -> Policy:
    return Policy(
        init=lambda key, obs, hist: particle.oracle_reset(key, multimodal),
        act=lambda carry, obs, hist, key: particle.oracle_act(carry, obs),
    )


def agent_policy(agent, agent_state) -> Policy:
    """A trained `IBCAgent` / `MSEAgent` acting on the flattened history.

    An IBC agent with `inference.warm_start` carries its last action: `init` runs cold
    inference on the first observation, each step then starts its chains around the carry.
    """
    inference = getattr(agent.config, "inference", None)
    if inference is None or inference.warm_start is None:
        return Policy(
            init=lambda key, obs, hist: jnp.zeros((), jnp.int32),
            act=lambda carry, obs, hist, key: (agent.act(agent_state, hist, key), carry),
        )

    def act(previous, obs, hist, key):
        action = agent.act(agent_state, hist, key, previous=previous)
        return action, action

    return Policy(init=lambda key, obs, hist: agent.act(agent_state, hist, key), act=act)
