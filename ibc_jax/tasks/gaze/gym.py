"""gymnasium wrapper of the pure gaze env (`ibc_jax.tasks.gaze.env`); needs `gymnasium`
(the `experiments` extra)."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from ibc_jax import rollout
from ibc_jax.tasks.gaze.env import GazeParams, reset, step
from ibc_jax.tasks.gaze.observation import HISTORY, ObservationLayout


def observation_space(params: GazeParams) -> gym.spaces.Box:
    """What the policy sees: `HISTORY` frames of `frame_obs_dim` values."""
    dim = HISTORY * ObservationLayout(params.time_to_go, params.speaking, params.speech_age,
                                       params.faces).dim
    return gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)


def action_space(params: GazeParams) -> gym.spaces.Box:
    """The change of gaze per frame, or the setpoint (rad), within the data's bounds."""
    return gym.spaces.Box(np.asarray(params.action_low), np.asarray(params.action_high), (2,),
                          np.float32)


class GazeGymEnv(gym.Env):
    """gymnasium.Env over the recorded episodes of `params` (a batch), stepping the same pure
    `reset` / `step`.

    `reset(seed=None, options={"episode": i})` picks episode `i` (default: random).
    Observation: the policy's input `[42]` float32 (`HISTORY` frames, the first tiled, as in
    `rollout.make_rollout`); action: `[2]` change of gaze (rad) in the data's bounds.
    """

    metadata = {"render_modes": []}

    def __init__(self, params: GazeParams):
        self.params = params
        self.observation_space = observation_space(params)
        self.action_space = action_space(params)
        self._reset = jax.jit(reset)
        self._step = jax.jit(step)
        self._episode = None
        self._state = None
        self._history = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        n = self.params.episode.goal.shape[0]
        i = (options or {}).get("episode")
        i = int(self.np_random.integers(n)) if i is None else int(i)
        self._episode = self.params.select(i)
        obs, self._state = self._reset(jax.random.key(0), self._episode)
        self._history = jnp.repeat(obs[None], HISTORY, axis=0)
        return np.asarray(self._history.reshape(-1), np.float32), {"episode": i}

    def step(self, action):
        obs, self._state, reward, done, info = self._step(
            jax.random.key(0), self._state, jnp.asarray(action, jnp.float32), self._episode)
        self._history = rollout.push_history(self._history, obs)
        info = {"pos": np.asarray(info["pos"]), "distance": float(-reward)}
        return (np.asarray(self._history.reshape(-1), np.float32), float(reward), bool(done),
                False, info)
