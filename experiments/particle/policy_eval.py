"""Collects oracle demonstrations of the N-D particle task (mirrors the original `policy_eval.py`).

    python -m experiments.particle.policy_eval --dim=2 --num_episodes=200 --replicas=10 \
        --dataset_path=data/tfds

writes `num_episodes * replicas` episodes as `replicas` TFRecord shards through the TFDS builder
`ParticleOracle` (config `dim_<N>`) under `--dataset_path`. Episodes are rolled out by the
vectorised, jitted environment; episode `i` uses seed `--seed + i`.
"""

from __future__ import annotations

import os

from absl import flags

from ibc_jax import cli

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_integer("num_episodes", 200, "Episodes per replica (shard).")
    flags.DEFINE_integer("replicas", 10, "Number of shards; total episodes = num_episodes * replicas.")
    flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir the dataset is written under.")
    flags.DEFINE_integer("dim", 2, "Dimension of the particle task.")
    flags.DEFINE_integer("seed", 0, "Seed of the first episode.")
    flags.DEFINE_enum("policy", "particle_green_then_blue",
                      ["particle_green_then_blue", "particle_multimodal"], "Demonstration policy.")
    flags.DEFINE_enum("task", "PARTICLE", ["PARTICLE"], "Task (only PARTICLE here).")


def main(argv):
    del argv
    os.makedirs(FLAGS.dataset_path, exist_ok=True)
    from data_prep.particle.collect import collect_dataset

    print(collect_dataset(FLAGS.dim, FLAGS.num_episodes, FLAGS.replicas, FLAGS.dataset_path,
                          FLAGS.seed, FLAGS.policy))


if __name__ == "__main__":
    define_flags()
    cli.run(main)
