"""The gaze-facilitation environment: the facilitator's head as a PD-controlled particle in
(yaw, pitch), one goal per episode, participants' gaze replayed from the recorded episode.

gymnax style: `GazeParams` (gains, rates, action bounds) and `EpisodeData` are data, `reset` /
`step` are pure functions; `make_rollout` scans the 49 control steps of a 50-frame episode with
`lax.scan`, vmapped over episodes; `GazeGymEnv` wraps the same functions for gymnasium.

Action semantics (consistent with the training data, where the action is the change of the
facilitator's gaze between consecutive frames): each frame the policy outputs a change `a`
(rad), clipped to `[action_low, action_high]` (the data's [a_min, a_max] within [-π/2, π/2]);
the PD setpoint for that frame is `current gaze + a` (clipped to the head's range ±π/2, the
paper's [-π/2, π/2] action space read as a position range), held for one frame (1/fps s)
while the PD law `u = kp (setpoint - x) - kv v` is integrated with `substeps` semi-implicit
Euler steps.
The default gains are critically damped with ω = 300 rad/s (kp = ω², kv = 2ω), so the head
settles within a frame (residual (1 + ω/fps) e^(-ω/fps) ≈ 5e-4 of the commanded change) and
fed the ground-truth actions the particle reproduces the human trajectory (see tests and
docs/gaze.md). The observed velocity is the frame difference × fps, as in the data.

Observation per frame: `data_prep.episodes.frame_observations` (21 values); the policy sees the
last two frames concatenated (42), the first frame tiled at the episode start.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from data_prep.episodes import FRAME_OBS_DIM, HISTORY, Episodes, frame_observations


@struct.dataclass
class GazeParams:
    """Controller and timing. `kp` [1/s²], `kv` [1/s], `fps` [Hz]; bounds `[2]` in rad/frame."""

    action_low: jnp.ndarray
    action_high: jnp.ndarray
    gaze_limit: float = float(np.pi / 2)  # head range: setpoints clipped to ±this (rad)
    kp: float = 9.0e4
    kv: float = 600.0
    fps: float = 30.0
    substeps: int = struct.field(pytree_node=False, default=50)
    # Ablation outside the paper: append the fraction of the episode still to go.
    time_feature: bool = struct.field(pytree_node=False, default=False)

    @classmethod
    def from_actions(cls, actions: np.ndarray, **kwargs) -> GazeParams:
        """Bounds = the data's per-axis [a_min, a_max] (`actions [N, 2]`), within [-π/2, π/2]."""
        a = np.asarray(actions).reshape(-1, 2)
        low = np.maximum(a.min(0), -np.pi / 2).astype(np.float32)
        high = np.minimum(a.max(0), np.pi / 2).astype(np.float32)
        return cls(action_low=jnp.asarray(low), action_high=jnp.asarray(high), **kwargs)


@struct.dataclass
class EpisodeData:
    """One recorded episode (or a batch, with a leading `[E]`): `participants [50, 5, 2]`,
    `mask [5]`, `goal [2]`, `start [2]` (gaze at frame 0), `start_vel [2]` (its velocity)."""

    participants: jnp.ndarray
    mask: jnp.ndarray
    goal: jnp.ndarray
    start: jnp.ndarray
    start_vel: jnp.ndarray

    @classmethod
    def from_episodes(cls, eps: Episodes) -> EpisodeData:
        f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
        return cls(participants=f32(eps.participants), mask=f32(eps.mask), goal=f32(eps.goal),
                   start=f32(eps.fac[:, 0]), start_vel=f32(eps.vel[:, 0]))


@struct.dataclass
class GazeState:
    """`pos [2]` gaze (rad), `vel [2]` head angular velocity (rad/s), `obs_vel [2]` frame
    difference × fps, `k` frame index, `prev_obs [21]` the previous frame's observation."""

    pos: jnp.ndarray
    vel: jnp.ndarray
    obs_vel: jnp.ndarray
    k: jnp.ndarray
    prev_obs: jnp.ndarray


def _frame_obs(params: GazeParams, state_pos, obs_vel, data: EpisodeData, k):
    parts = jax.lax.dynamic_index_in_dim(data.participants, k, axis=0, keepdims=True)
    last = data.participants.shape[0] - 1
    tl = jnp.reshape((last - k) / last, (1, 1)) if params.time_feature else None
    return frame_observations(state_pos[None], obs_vel[None], data.goal, parts, data.mask,
                              xp=jnp, time_left=tl)[0]


def reset(params: GazeParams, data: EpisodeData):
    """`(observation [42], state)` at frame 0 of one episode."""
    k = jnp.zeros((), jnp.int32)
    obs = _frame_obs(params, data.start, data.start_vel, data, k)
    state = GazeState(pos=data.start, vel=jnp.zeros(2), obs_vel=data.start_vel, k=k,
                      prev_obs=obs)
    return jnp.concatenate([obs] * HISTORY), state


def pd_frame(params: GazeParams, pos, vel, setpoint):
    """Integrates the PD law over one frame; returns `(pos, vel)`."""
    dt = 1.0 / (params.fps * params.substeps)

    def sub(carry, _):
        x, v = carry
        v = v + (params.kp * (setpoint - x) - params.kv * v) * dt
        return (x + v * dt, v), None

    (pos, vel), _ = jax.lax.scan(sub, (pos, vel), None, length=params.substeps)
    return pos, vel


def step(params: GazeParams, state: GazeState, action, data: EpisodeData):
    """One control step (one frame). Returns `(observation [42], state, reward, done)`;
    reward = −distance to the goal (rad); done after frame 49 is reached."""
    a = jnp.clip(action, params.action_low, params.action_high)
    setpoint = jnp.clip(state.pos + a, -params.gaze_limit, params.gaze_limit)
    pos, vel = pd_frame(params, state.pos, state.vel, setpoint)
    obs_vel = (pos - state.pos) * params.fps
    k = state.k + 1
    obs = _frame_obs(params, pos, obs_vel, data, k)
    new = GazeState(pos=pos, vel=vel, obs_vel=obs_vel, k=k, prev_obs=obs)
    reward = -jnp.linalg.norm(pos - data.goal)
    done = k >= data.participants.shape[0] - 1
    return jnp.concatenate([state.prev_obs, obs]), new, reward, done


def make_rollout(policy, num_steps: int = 49):
    """`rollout(policy_state, params, data [E], key) -> (positions [E, 50, 2], actions [E, 49, 2])`.

    `policy(policy_state, obs [E, 42], key) -> actions [E, 2]` (e.g. `agent.act`). One jitted
    `lax.scan` over the steps; env reset / step vmapped over episodes.
    """
    v_reset = jax.vmap(reset, in_axes=(None, 0))
    v_step = jax.vmap(step, in_axes=(None, 0, 0, 0))

    @jax.jit
    def rollout(policy_state, params, data, key):
        obs, state = v_reset(params, data)

        def body(carry, k):
            obs, state = carry
            action = policy(policy_state, obs, jax.random.fold_in(key, k))
            obs, state, _, _ = v_step(params, state, action, data)
            return (obs, state), (state.pos, action)

        _, (pos, actions) = jax.lax.scan(body, (obs, state), jnp.arange(num_steps))
        positions = jnp.concatenate([data.start[None], pos], axis=0)
        return jnp.swapaxes(positions, 0, 1), jnp.swapaxes(actions, 0, 1)

    return rollout


def make_replay(num_steps: int = 49):
    """`replay(params, data, actions [E, 49, 2]) -> positions [E, 50, 2]`: ground-truth actions
    fed to the controller, one jitted scan."""
    v_reset = jax.vmap(reset, in_axes=(None, 0))
    v_step = jax.vmap(step, in_axes=(None, 0, 0, 0))

    @jax.jit
    def replay(params, data, actions):
        _, state = v_reset(params, data)

        def body(state, a):
            _, state, _, _ = v_step(params, state, a, data)
            return state, state.pos

        _, pos = jax.lax.scan(body, state, jnp.swapaxes(actions, 0, 1)[:num_steps])
        return jnp.swapaxes(jnp.concatenate([data.start[None], pos], 0), 0, 1)

    return replay


class GazeGymEnv(gym.Env):
    """gymnasium.Env over recorded episodes, stepping the same pure `reset` / `step`.

    `reset(seed=None, options={"episode": i})` picks episode `i` (default: random).
    Observation: `[42]` float32; action: `[2]` change of gaze (rad) in the data's bounds.
    """

    metadata = {"render_modes": []}

    def __init__(self, episodes: Episodes, params: GazeParams):
        self.data = EpisodeData.from_episodes(episodes)
        self.params = params
        dim = HISTORY * (FRAME_OBS_DIM + int(params.time_feature))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = gym.spaces.Box(np.asarray(params.action_low),
                                           np.asarray(params.action_high), (2,), np.float32)
        self._reset = jax.jit(reset)
        self._step = jax.jit(step)
        self._episode = None
        self._state = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        n = self.data.goal.shape[0]
        i = (options or {}).get("episode")
        i = int(self.np_random.integers(n)) if i is None else int(i)
        self._episode = jax.tree_util.tree_map(lambda x: x[i], self.data)
        obs, self._state = self._reset(self.params, self._episode)
        return np.asarray(obs, np.float32), {"episode": i}

    def step(self, action):
        obs, self._state, reward, done = self._step(
            self.params, self._state, jnp.asarray(action, jnp.float32), self._episode)
        info = {"pos": np.asarray(self._state.pos), "distance": float(-reward)}
        return np.asarray(obs, np.float32), float(reward), bool(done), False, info
