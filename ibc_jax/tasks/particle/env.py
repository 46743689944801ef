"""The N-D particle task of the original IBC, as pure functions on pytrees (gymnax style).

An agent at `pos [N]` in the unit cube must reach a first goal, then a second one. Actions are
position setpoints in `[0, 1]^N` for a PD controller, `u = k_p (action - pos) - k_v vel`,
integrated by explicit Euler (`pos += vel dt; vel += u dt`) `repeat_actions` times per control
step. An episode is `n_steps` control steps.

    params = EnvParams(dim=2)
    obs, state = reset(key, params)                  # obs: dict of [N] float32 arrays
    obs, state, reward, done, info = step(key, state, action, params)

`step` is deterministic (the task has no process noise): it takes a key only to follow the
protocol of `ibc_jax.rollout` (`ENV`), and ignores it. Both functions jit and vmap (over keys /
states) as they are. Metrics (`metrics(state, params)`) are the original
four: minimum distance to the first goal over the episode, minimum distance to the second goal,
final distance to the second goal, and success (all three below `goal_distance`). Distances are
recorded after each control step.

Observation keys are flattened in sorted order (`OBS_KEYS`), as `tf.nest` orders the original's
dict: `pos_agent, pos_first_goal, pos_second_goal, vel_agent` → `[4 N]`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ibc_jax import rollout

OBS_KEYS = ("pos_agent", "pos_first_goal", "pos_second_goal", "vel_agent")
METRIC_KEYS = ("avg_dist_first_goal", "avg_dist_second_goal", "avg_final_dist_second_goal",
               "success")


@struct.dataclass
class EnvParams:
    """Constants of the original task. `dim`, `n_steps`, `repeat_actions` are static (shapes)."""

    dim: int = struct.field(pytree_node=False, default=2)
    n_steps: int = struct.field(pytree_node=False, default=50)
    repeat_actions: int = struct.field(pytree_node=False, default=10)
    k_p: float = 10.0
    k_v: float = 5.0
    dt: float = 0.005
    goal_distance: float = 0.05


@struct.dataclass
class EnvState:
    """`pos`, `vel`, `first_goal`, `second_goal`: `[N]`; `t`: control steps taken (int32);
    `min_dist_first`, `min_dist_second`: running minima of the distances to the goals."""

    pos: jnp.ndarray
    vel: jnp.ndarray
    first_goal: jnp.ndarray
    second_goal: jnp.ndarray
    t: jnp.ndarray
    min_dist_first: jnp.ndarray
    min_dist_second: jnp.ndarray


def observation(state: EnvState) -> dict[str, jnp.ndarray]:
    """The observation dict (each value `[N]`)."""
    return {
        "pos_agent": state.pos,
        "pos_first_goal": state.first_goal,
        "pos_second_goal": state.second_goal,
        "vel_agent": state.vel,
    }


def flatten_obs(obs: dict) -> jnp.ndarray:
    """Dict observation `{key: [..., N]}` → `[..., 4 N]` in `OBS_KEYS` order (numpy or jax)."""
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise KeyError(f"observation lacks key(s) {missing}; expected {OBS_KEYS}")
    xp = jnp if any(isinstance(obs[k], jax.Array) for k in OBS_KEYS) else __import__("numpy")
    return xp.concatenate([xp.asarray(obs[k]) for k in OBS_KEYS], axis=-1)


def _distances(pos, state: EnvState):
    return jnp.linalg.norm(pos - state.first_goal), jnp.linalg.norm(pos - state.second_goal)


def reset(key: jax.Array, params: EnvParams) -> tuple[dict, EnvState]:
    """Agent and both goals uniform in `[0, 1]^N`, velocity zero."""
    k_pos, k_first, k_second = jax.random.split(key, 3)
    shape = (params.dim,)
    pos = jax.random.uniform(k_pos, shape)
    state = EnvState(
        pos=pos,
        vel=jnp.zeros(shape),
        first_goal=jax.random.uniform(k_first, shape),
        second_goal=jax.random.uniform(k_second, shape),
        t=jnp.zeros((), jnp.int32),
        min_dist_first=jnp.asarray(jnp.inf, jnp.float32),
        min_dist_second=jnp.asarray(jnp.inf, jnp.float32),
    )
    d_first, d_second = _distances(pos, state)
    state = state.replace(min_dist_first=d_first, min_dist_second=d_second)
    return observation(state), state


def pd_substep(pos, vel, action, params: EnvParams):
    """One Euler step of the PD-controlled point mass (all `[N]`)."""
    u = params.k_p * (action - pos) - params.k_v * vel
    return pos + vel * params.dt, vel + u * params.dt


def is_success(state: EnvState, params: EnvParams) -> jnp.ndarray:
    final = jnp.linalg.norm(state.pos - state.second_goal)
    return (
        (state.min_dist_first < params.goal_distance)
        & (state.min_dist_second < params.goal_distance)
        & (final < params.goal_distance)
    )


def step(key: jax.Array, state: EnvState, action: jnp.ndarray, params: EnvParams):
    """One control step with setpoint `action [N]` (clipped to `[0, 1]`); `key` is unused.

    Returns `(obs, state, reward, done, info)`; reward is 1.0 on the last step of a successful
    episode and 0 otherwise; `done` once `n_steps` control steps have been taken.
    """
    del key
    action = jnp.clip(jnp.asarray(action, jnp.float32), 0.0, 1.0)

    def body(carry, _):
        pos, vel = pd_substep(*carry, action, params)
        return (pos, vel), None

    (pos, vel), _ = jax.lax.scan(body, (state.pos, state.vel), None, length=params.repeat_actions)
    d_first, d_second = _distances(pos, state)
    state = state.replace(
        pos=pos,
        vel=vel,
        t=state.t + 1,
        min_dist_first=jnp.minimum(state.min_dist_first, d_first),
        min_dist_second=jnp.minimum(state.min_dist_second, d_second),
    )
    done = state.t >= params.n_steps
    success = is_success(state, params)
    reward = jnp.where(done & success, 1.0, 0.0)
    return observation(state), state, reward, done, {"success": success}


def metrics(state: EnvState, params: EnvParams) -> dict[str, jnp.ndarray]:
    """The four original metrics of one (finished) episode; average them over episodes."""
    return {
        "avg_dist_first_goal": state.min_dist_first,
        "avg_dist_second_goal": state.min_dist_second,
        "avg_final_dist_second_goal": jnp.linalg.norm(state.pos - state.second_goal),
        "success": is_success(state, params).astype(jnp.float32),
    }


ENV = rollout.Env(reset=reset, step=step, flatten=flatten_obs,
                  num_steps=lambda params: params.n_steps)


def make_evaluator(policy_fn, params: EnvParams, num_episodes: int, seed: int,
                   sequence_length: int = 2):
    """`evaluate(policy_state) -> {metric: mean over episodes}` jitted once.

    `policy_fn(policy_state) -> Policy` builds the policy from a pytree (e.g. an `AgentState`),
    so the same compiled function serves every evaluation during training. Episode `i` is the
    one of `jax.random.key(seed + i)` (`rollout.seed_keys`).
    """
    run = rollout.make_rollout(ENV, policy_fn, sequence_length)
    keys = rollout.seed_keys(seed, num_episodes)

    @jax.jit
    def evaluate(policy_state):
        _, final = run(policy_state, params, keys)
        return jax.tree_util.tree_map(jnp.mean, episode_metrics(final, params))

    return lambda policy_state: {k: float(v) for k, v in evaluate(policy_state).items()}


def episode_metrics(final: EnvState, params: EnvParams) -> dict[str, jnp.ndarray]:
    """`metrics` of a batch of finished episodes (`final` with a leading `[E]`): `{k: [E]}`."""
    return jax.vmap(metrics, in_axes=(0, None))(final, params)


# -- oracles --------------------------------------------------------------------------------------

@struct.dataclass
class OracleState:
    """`order`: 0 = first goal then second, 1 = second then first; `phase`: targets reached."""

    order: jnp.ndarray
    phase: jnp.ndarray


ORACLE_THRESHOLD = 0.01


def oracle_reset(key: jax.Array, multimodal: bool = False) -> OracleState:
    """The original oracle always goes first → second; the multimodal one draws the order.

    The reversed order (second goal, then first) ends at the first goal, so it does not solve
    the task as scored; it exists to make demonstrations multimodal.
    """
    order = jax.random.bernoulli(key).astype(jnp.int32) if multimodal else jnp.int32(0)
    return OracleState(order=jnp.asarray(order, jnp.int32), phase=jnp.zeros((), jnp.int32))


def oracle_act(ostate: OracleState, obs: dict, threshold: float = ORACLE_THRESHOLD):
    """Setpoint `[N]`: the current target, switching once the agent is within `threshold`.

    Returns `(action, new_oracle_state)`.
    """
    goals = jnp.stack([obs["pos_first_goal"], obs["pos_second_goal"]])
    first_target = goals[ostate.order]
    reached = jnp.linalg.norm(obs["pos_agent"] - first_target) < threshold
    phase = jnp.where((ostate.phase == 0) & reached, 1, ostate.phase)
    target = goals[jnp.where(phase == 0, ostate.order, 1 - ostate.order)]
    return target, ostate.replace(phase=phase)


def oracle_policy(multimodal: bool = False) -> rollout.Policy:
    """The oracle as a `rollout.Policy` (acts on the dict observation, ignores the history)."""
    return rollout.Policy(
        init=lambda key, obs, hist: oracle_reset(key, multimodal),
        act=lambda carry, obs, hist, key: oracle_act(carry, obs),
    )
