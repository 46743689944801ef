"""Gymnasium wrapper of the functional particle environment, registered as `ibc_jax/Particle-v0`
when this module is imported (and only then).

    import gymnasium as gym
    import ibc_jax.tasks.particle.gym  # registers the id
    env = gym.make("ibc_jax/Particle-v0", dim=2, render_mode="rgb_array")

`reset(seed=s)` starts the episode of `jax.random.key(s)`, split as `rollout.episode_keys` does,
and step `t` uses the step key `fold_in(reset key, t)`, as `rollout.make_rollout` does, so it is
the same episode the vectorised evaluator plays for seed `s`. Observations are dicts of float32
`[dim]` arrays (`pos_agent`, `pos_first_goal`, `pos_second_goal`, `vel_agent`);
`flatten_observation` gives the data layer's flat layout. Episodes end (`truncated=True`, a
fixed horizon) after 50 control steps; `info` then holds the four original metrics. The spaces
are functions of the environment's `EnvParams` (`observation_space`, `action_space`).
"""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np
from gymnasium import spaces

from ibc_jax import rollout
from ibc_jax.tasks.particle import env as particle

ENV_ID = "ibc_jax/Particle-v0"


def flatten_observation(obs: dict) -> np.ndarray:
    """Dict observation → `[4 dim]` float32, in the data layer's (`particle.OBS_KEYS`) order."""
    return np.asarray(particle.flatten_obs({k: np.asarray(v) for k, v in obs.items()}),
                      np.float32)


def observation_space(params: particle.EnvParams) -> spaces.Dict:
    """Goals lie in [0, 1]; the under-damped PD loop (damping ratio 0.79) can overshoot a
    setpoint by under 2 %, so the agent's box has a margin. Speeds stay < 3."""
    box = lambda lo, hi: spaces.Box(lo, hi, (params.dim,), np.float32)
    return spaces.Dict({
        "pos_agent": box(-0.25, 1.25),
        "pos_first_goal": box(0.0, 1.0),
        "pos_second_goal": box(0.0, 1.0),
        "vel_agent": box(-10.0, 10.0),
    })


def action_space(params: particle.EnvParams) -> spaces.Box:
    """Position setpoints in the unit cube."""
    return spaces.Box(0.0, 1.0, (params.dim,), np.float32)


class ParticleEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, dim: int = 2, render_mode: str | None = None, image_size: int = 256):
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.params = particle.EnvParams(dim=int(dim))
        self.render_mode = render_mode
        self.image_size = image_size
        self.observation_space = observation_space(self.params)
        self.action_space = action_space(self.params)
        self._reset = jax.jit(particle.reset, static_argnums=1)
        self._step = jax.jit(particle.step, static_argnums=3)
        self._state = None
        self._key = None
        self._path: list[np.ndarray] = []

    def _obs(self, obs) -> dict:
        return {k: np.asarray(obs[k], np.float32) for k in particle.OBS_KEYS}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self._key, _, _ = rollout.episode_keys(jax.random.key(seed))
        obs, self._state = self._reset(self._key, self.params)
        obs = self._obs(obs)
        self._path = [obs["pos_agent"]]
        return obs, {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32)
        if action.shape != (self.params.dim,):
            raise ValueError(f"action has shape {action.shape}, expected ({self.params.dim},)")
        key = jax.random.fold_in(self._key, int(self._state.t))
        obs, self._state, reward, done, info = self._step(key, self._state, action, self.params)
        obs = self._obs(obs)
        self._path.append(obs["pos_agent"])
        done = bool(done)
        info = {"success": bool(info["success"])}
        if done:
            final = particle.metrics(self._state, self.params)
            info.update({k: float(v) for k, v in final.items()})
        return obs, float(reward), False, done, info

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from ibc_jax.tasks.particle import render

        return render.draw(np.stack(self._path), np.asarray(self._state.first_goal),
                           np.asarray(self._state.second_goal), self.image_size)


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="ibc_jax.tasks.particle.gym:ParticleEnv",
                 max_episode_steps=None)
