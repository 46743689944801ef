"""Collects oracle demonstrations of the N-D particle task (mirrors the original `policy_eval.py`).

    python -m experiments.particle.policy_eval --dim=2 --num_episodes=200 --replicas=10 \
        --dataset_path=data/tfds

writes `num_episodes * replicas` episodes as `replicas` TFRecord shards through the TFDS builder
`ParticleOracle` (config `dim_<N>`) under `--dataset_path`. Episodes are rolled out by the
vectorised, jitted environment; episode `i` uses seed `--seed + i`.
"""

from __future__ import annotations

import os
import time

from absl import app, flags, logging

FLAGS = flags.FLAGS
flags.DEFINE_integer("num_episodes", 200, "Episodes per replica (shard).")
flags.DEFINE_integer("replicas", 10, "Number of shards; total episodes = num_episodes * replicas.")
flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir the dataset is written under.")
flags.DEFINE_integer("dim", 2, "Dimension of the particle task.")
flags.DEFINE_integer("seed", 0, "Seed of the first episode.")
flags.DEFINE_enum("policy", "particle_green_then_blue",
                  ["particle_green_then_blue", "particle_multimodal"], "Demonstration policy.")
flags.DEFINE_enum("task", "PARTICLE", ["PARTICLE"], "Task (only PARTICLE here).")


POLICIES = {"particle_green_then_blue": "oracle", "particle_multimodal": "oracle_multimodal"}


def collect(dim: int, num_episodes: int, replicas: int, dataset_path: str, seed: int,
            policy: str = "particle_green_then_blue") -> dict:
    from ibc_jax.data import particle_tfds

    total = num_episodes * replicas
    if total < replicas or replicas < 1:
        raise ValueError(f"need num_episodes >= 1 and replicas >= 1, got {num_episodes}, {replicas}")
    start = time.time()
    episodes = particle_tfds.collect_episodes(dim, total, seed, POLICIES[policy])
    rollout_s = time.time() - start
    success = float(episodes["metrics"]["success"].mean())
    particle_tfds.write_dataset(episodes, dim, dataset_path, replicas, POLICIES[policy])
    summary = dict(dim=dim, episodes=total, shards=replicas, oracle_success=success,
                   rollout_s=round(rollout_s, 2), total_s=round(time.time() - start, 2),
                   path=particle_tfds.dataset_dir(dataset_path, dim))
    logging.info("collected %s", summary)
    return summary


def main(argv):
    del argv
    os.makedirs(FLAGS.dataset_path, exist_ok=True)
    print(collect(FLAGS.dim, FLAGS.num_episodes, FLAGS.replicas, FLAGS.dataset_path, FLAGS.seed,
                  FLAGS.policy))


if __name__ == "__main__":
    app.run(main)
