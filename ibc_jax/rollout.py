"""One environment protocol, one policy protocol and one jitted rollout builder for every task.

An *environment* (gymnax style) is a pair of pure functions on pytrees, its constants and data
in `params` (a flax struct):

    reset(key, params) -> (obs, state)
    step(key, state, action, params) -> (obs, state, reward, done, info)

plus `flatten(obs) -> [D]`, the observation as the flat vector a policy's history stacks, and
`num_steps(params)`, the (static) number of control steps of an episode. `batch_axes(params)`
says how `params` is batched over episodes: `None` when every episode shares it (the particle
task draws its episodes from the reset key), or a pytree prefix of `vmap` axes (the gaze task
replays recorded episodes held in `params`).

A *policy* is a pair of pure functions

    init(key, obs, history) -> carry
    act(carry, obs, history, key) -> (action, carry)

where `history [H * D]` is the flattened last `H` observations, oldest first, the first
observation tiled at the episode start. The oracle keeps its phase in `carry`; an IBC agent with
warm-started inference its previous action (cold inference at `init`); a chunking policy
(`chunk_policy`) its current plan(s) of the next steps and how many of them it has executed.

`make_rollout` turns an environment and `policy_fn(policy_state) -> Policy` into one jitted
`lax.scan` over the steps, the environment vmapped over episodes. The policy runs either
per episode (vmapped, its own keys: `episode_keys`) or on the whole batch at once
(`batch_policy=True`: `obs [E, ...]`, `history [E, H * D]`, one key per step), as a trained
agent acts on several environments.

Keys. Per-episode policies: rollout keys `[E]`, episode `i` splits `keys[i]` with `episode_keys`
into (reset, policy-init, policy-step base); step `t` acts with `fold_in(step base, t)`, the
environment steps with `fold_in(reset key, t)`. A gymnasium loop that does the same plays the
same episode. Batch policies: one rollout key `k`; step `t` acts with `fold_in(k, t)`, the
policy inits with `fold_in(k, T)` and episode `i` resets with `fold_in(fold_in(k, T + 1), i)`
(`T` = steps per episode).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


class Env(NamedTuple):
    """A task's environment as pure functions (see the module docstring)."""

    reset: Callable
    step: Callable
    flatten: Callable
    num_steps: Callable[[Any], int]
    batch_axes: Callable[[Any], Any] = lambda params: None


class Policy(NamedTuple):
    init: Callable
    act: Callable


def episode_keys(key: jax.Array):
    """`(reset key, policy-init key, per-step policy key base)` of one episode."""
    k_reset, k_init, k_act = jax.random.split(key, 3)
    return k_reset, k_init, k_act


def seed_keys(seed: int, num_episodes: int) -> jax.Array:
    """`[num_episodes]` keys: episode `i` of an evaluation with seed `s` is `jax.random.key(s + i)`."""
    return jax.vmap(jax.random.key)(seed + jnp.arange(num_episodes))


def push_history(history: jnp.ndarray, flat_obs: jnp.ndarray) -> jnp.ndarray:
    """Drops the oldest row of `history [..., H, D]` and appends `flat_obs [..., D]`."""
    return jnp.concatenate([history[..., 1:, :], flat_obs[..., None, :]], axis=-2)


def make_rollout(env: Env, policy_fn: Callable[[Any], Policy], history: int = 2,
                 batch_policy: bool = False):
    """`rollout(policy_state, params, keys) -> (trajectory, final_state)`, jitted.

    `keys`: `[E]` episode keys (per-episode policy), or one key (`batch_policy`; `E` is then the
    batch size of `params`, see `Env.batch_axes`). `policy_fn(policy_state) -> Policy` builds
    the policy from a pytree (e.g. an `AgentState`), so one compilation serves every state.

    `trajectory` (leading axes `[E, T]`): "observation" (the observation each action was chosen
    from, the environment's pytree), "action", "history" (`[E, T, history * D]`, what the policy
    saw), "reward", "done", "info" (the environment's per-step info pytree); `final_state` `[E]`.
    """

    def rollout(policy_state, params, keys):
        policy = policy_fn(policy_state)
        axes = env.batch_axes(params)
        num_steps = env.num_steps(params)
        if batch_policy:
            if axes is None:
                raise ValueError("a batch policy needs params batched over episodes "
                                 "(Env.batch_axes)")
            size = jax.vmap(lambda p: jnp.zeros(()), in_axes=(axes,))(params).shape[0]
            reset_keys = jax.vmap(lambda i: jax.random.fold_in(
                jax.random.fold_in(keys, num_steps + 1), i))(jnp.arange(size))
            step_keys = lambda t: jax.vmap(lambda k: jax.random.fold_in(k, t))(reset_keys)
            init_key, act_key = jax.random.fold_in(keys, num_steps), lambda t: (
                jax.random.fold_in(keys, t))
            init, act = policy.init, policy.act
        else:
            reset_keys, init_key, act_base = jax.vmap(episode_keys)(keys)
            step_keys = lambda t: jax.vmap(lambda k: jax.random.fold_in(k, t))(reset_keys)
            act_key = lambda t: jax.vmap(lambda k: jax.random.fold_in(k, t))(act_base)
            init, act = jax.vmap(policy.init), jax.vmap(policy.act)
        v_reset = jax.vmap(env.reset, in_axes=(0, axes))
        v_step = jax.vmap(env.step, in_axes=(0, 0, 0, axes))
        v_flatten = jax.vmap(env.flatten)

        obs, state = v_reset(reset_keys, params)
        flat = v_flatten(obs)
        hist = jnp.repeat(flat[:, None], history, axis=1)  # [E, H, D]: the first one tiled
        carry = init(init_key, obs, hist.reshape(hist.shape[0], -1))

        def body(c, t):
            obs, state, carry, hist = c
            flat_hist = hist.reshape(hist.shape[0], -1)
            action, carry = act(carry, obs, flat_hist, act_key(t))
            action = jnp.asarray(action, jnp.float32)
            next_obs, state, reward, done, info = v_step(step_keys(t), state, action, params)
            out = {"observation": obs, "action": action, "history": flat_hist,
                   "reward": reward, "done": done, "info": info}
            return (next_obs, state, carry, push_history(hist, v_flatten(next_obs))), out

        (_, state, _, _), trajectory = jax.lax.scan(
            body, (obs, state, carry, hist), jnp.arange(num_steps))
        return jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), trajectory), state

    return jax.jit(rollout)


def agent_policy(agent, agent_state) -> Policy:
    """A trained `IBCAgent` / `MSEAgent` acting on the flattened history (one episode's
    `[H * D]` or a batch's `[E, H * D]`).

    An IBC agent with `inference.warm_start` (or `coherence`) carries its last action: `init`
    runs cold inference on the first observation, each step then starts its chains around the
    carry (or prefers samples near it).
    """
    inference = getattr(agent.config, "inference", None)
    if inference is None or (inference.warm_start is None and not inference.coherence):
        return Policy(
            init=lambda key, obs, hist: jnp.zeros((), jnp.int32),
            act=lambda carry, obs, hist, key: (agent.act(agent_state, hist, key), carry),
        )

    def act(previous, obs, hist, key):
        action = agent.act(agent_state, hist, key, previous=previous)
        return action, action

    return Policy(init=lambda key, obs, hist: agent.act(agent_state, hist, key), act=act)


class ChunkCarry(struct.PyTreeNode):
    """What a chunking policy carries: `plans [..., N, H, A]` (newest first; env-unit actions
    for the H steps from the step each was made at), `filled` plans made so far (≤ N), `since`
    steps executed since the newest plan (int32 scalars)."""

    plans: jnp.ndarray
    filled: jnp.ndarray
    since: jnp.ndarray


def shift_plan(plan: jnp.ndarray, steps: int) -> jnp.ndarray:
    """`plan [..., H, A]` advanced by `steps`: its remaining steps first, then the last step
    repeated (where a re-plan `steps` later would start from)."""
    rest = plan[..., steps:, :]
    pad = jnp.repeat(plan[..., -1:, :], steps, axis=-2)
    return jnp.concatenate([rest, pad], axis=-2)


def chunk_policy(plan: Callable, horizon: int, execute: int, num_plans: int = 1,
                 ensemble: float | None = None, warm_plan: Callable | None = None,
                 lead: int = 0) -> Policy:
    """Action chunks in receding horizon: `plan(obs, history, key) -> [..., horizon, A]` is
    called on the first step and then every `execute` steps (exactly `execute` steps of each
    plan are executed, the rest is dropped at the re-plan); between plans the carry holds it.

    `ensemble` (ACT's temporal ensembling): the action of a step is the mean of the predictions
    for it of the last `num_plans` plans still covering it (a plan made `age` steps ago covers
    the step when age < horizon), weighted exp(−ensemble·i), i = 0 for the oldest; `None`: the
    newest plan's. Re-planning is a `lax.cond` on a scalar, so a batch policy plans once per
    `execute` steps for all its episodes (vmapped per-episode policies compute both branches,
    with the same result).

    `warm_plan(obs, history, key, previous) -> [..., horizon, A]`: re-plans after the first
    start from `previous`, the newest plan advanced by `execute` steps (`shift_plan`), e.g. an
    IBC agent's warm-started chains; the first plan is `plan`'s (cold).

    `lead` L: the step `age` steps after a plan executes the plan's step `age + L` (clipped to
    its last), i.e. the plan `L` steps ahead — feed-forward for a servo that lags by L steps.
    """
    if not 1 <= execute <= horizon:
        raise ValueError(f"execute must be in [1, horizon = {horizon}], got {execute}")
    if not 0 <= lead <= horizon - execute:
        raise ValueError(f"lead must be in [0, horizon - execute = {horizon - execute}], "
                         f"got {lead}")
    if num_plans < 1 or (ensemble is None and num_plans != 1):
        raise ValueError(f"num_plans must be 1 without ensembling, >= 1 with, got {num_plans}")

    def init(key, obs, hist):
        shape = jax.eval_shape(plan, obs, hist, key)  # [..., H, A]
        plans = jnp.zeros(shape.shape[:-2] + (num_plans,) + shape.shape[-2:], shape.dtype)
        return ChunkCarry(plans=plans, filled=jnp.zeros((), jnp.int32),
                          since=jnp.full((), execute, jnp.int32))  # the first step plans

    def act(carry: ChunkCarry, obs, hist, key):
        def replan(c):
            if warm_plan is None:
                new = plan(obs, hist, key)
            else:
                new = jax.lax.cond(
                    c.filled == 0, lambda: plan(obs, hist, key),
                    lambda: warm_plan(obs, hist, key, shift_plan(c.plans[..., 0, :, :],
                                                                  execute)))
            new = new[..., None, :, :]
            plans = jnp.concatenate([new, c.plans[..., :-1, :, :]], axis=-3)
            return ChunkCarry(plans=plans, filled=jnp.minimum(c.filled + 1, num_plans),
                              since=jnp.zeros((), jnp.int32))

        c = jax.lax.cond(carry.since >= execute, replan, lambda c: c, carry)
        n = jnp.arange(num_plans)
        age = c.since + n * execute                               # [N] steps since plan n
        idx = jnp.clip(age + lead, 0, horizon - 1)
        pred = c.plans[..., n, idx, :]                            # [..., N, A]
        if ensemble is None:
            action = pred[..., 0, :]
        else:
            valid = (n < c.filled) & (age < horizon)
            rank = jnp.sum(valid) - 1 - n                          # 0 = the oldest valid plan
            w = jnp.where(valid, jnp.exp(-ensemble * rank.astype(pred.dtype)), 0.0)
            action = jnp.tensordot(pred, w, axes=([-2], [0])) / jnp.sum(w)
        return action, c.replace(since=c.since + 1)

    return Policy(init=init, act=act)
