"""Collecting particle demonstrations: the oracle rolled out in the vectorised, jitted
environment (`ibc_jax.rollout.make_rollout`), written as TFDS shards (`data_prep.particle.tfds`).

Episode `i` of a collection with seed `s` is the episode of `jax.random.key(s + i)`.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from data_prep.particle import tfds as particle_tfds
from ibc_jax import rollout
from ibc_jax.errors import UserError
from ibc_jax.tasks.particle import env as particle

# The original's policy names → the oracle variant (`particle.oracle_policy(multimodal)`).
POLICIES = {"particle_green_then_blue": "oracle", "particle_multimodal": "oracle_multimodal"}
ORACLES = {"oracle": False, "oracle_multimodal": True}


def collect_episodes(dim: int, num_episodes: int, seed: int, policy: str = "oracle") -> dict:
    """Numpy episodes of `policy` ("oracle" or "oracle_multimodal"), seeds `seed + i`.

    Returns {"observation": {k: [E, T, dim]}, "action": [E, T, dim], "metrics": {k: [E]}}.
    """
    if policy not in ORACLES:
        raise ValueError(f"policy must be one of {sorted(ORACLES)}, got {policy!r}")
    params = particle.EnvParams(dim=dim)
    run = rollout.make_rollout(particle.ENV, lambda _: particle.oracle_policy(ORACLES[policy]))
    episode, final = run(None, params, rollout.seed_keys(seed, num_episodes))
    episode, metrics = jax.device_get((episode, particle.episode_metrics(final, params)))
    return {
        "observation": {k: np.asarray(v) for k, v in episode["observation"].items()},
        "action": np.asarray(episode["action"]),
        "metrics": {k: np.asarray(v) for k, v in metrics.items()},
    }


def collect_dataset(dim: int, num_episodes: int, replicas: int, dataset_path: str, seed: int,
                    policy: str = "particle_green_then_blue") -> dict:
    """`num_episodes * replicas` episodes of `policy` (original names) in `replicas` shards."""
    if num_episodes < 1 or replicas < 1:
        raise UserError(
            f"need num_episodes >= 1 and replicas >= 1, got {num_episodes}, {replicas}")
    if policy not in POLICIES:
        raise UserError(f"policy must be one of {sorted(POLICIES)}, got {policy!r}")
    start = time.time()
    with particle_tfds.dataset_lock(dataset_path, dim):  # before collecting: one job at a time
        episodes = collect_episodes(dim, num_episodes * replicas, seed, POLICIES[policy])
        rollout_s = time.time() - start
        particle_tfds.write_dataset(episodes, dim, dataset_path, replicas, POLICIES[policy])
    return dict(dim=dim, episodes=num_episodes * replicas, shards=replicas,
                oracle_success=float(episodes["metrics"]["success"].mean()),
                rollout_s=round(rollout_s, 2), total_s=round(time.time() - start, 2),
                path=particle_tfds.dataset_dir(dataset_path, dim))
