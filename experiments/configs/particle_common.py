"""Shared pieces of the particle experiment configs (`particle_*.py` in this folder).

Every particle config is `base_config(agent)` (core defaults = the original particle values) plus:

* `data`: task dimension, TFDS data dir, sequence length, how much oracle data to collect;
* `eval`: evaluation episodes / seed (the original evaluates every 10k steps);
* a *schedule*: `get_config("original")` (the default, the original gin values) or
  `get_config("cpu")`, sized for this project's 2-core CPU (documented in docs/particle.md).
  Pick it on the command line: `--config=experiments/configs/particle_ibc_langevin.py:cpu`.
"""

from __future__ import annotations

import ml_collections

from ibc_jax.configs import base_config

SCHEDULES = ("original", "cpu", "tiny")


def particle_base(schedule: str | None, agent: str = "ibc") -> ml_collections.ConfigDict:
    schedule = schedule or "original"
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    c = base_config(agent)
    c.schedule = schedule
    c.data = ml_collections.ConfigDict(dict(
        dim=2, dataset_path="data/tfds", sequence_length=2, num_episodes=200, replicas=10,
        seed=0, policy="particle_green_then_blue",
    ))
    # Evaluation seeds are far from the data seeds (0 … 1999): unseen episodes.
    c.eval = ml_collections.ConfigDict(dict(num_episodes=20, seed=1_000_000))
    c.train.num_steps = 100_000
    c.train.batch_size = 512
    c.train.eval_every = 10_000
    c.train.checkpoint_every = 10_000
    c.train.log_every = 100
    return c


def apply_cpu_schedule(c: ml_collections.ConfigDict, num_steps: int) -> None:
    """Shorter run, smaller batches; evaluation only at the end."""
    c.train.num_steps = num_steps
    c.train.eval_every = 0
    c.train.checkpoint_every = 1_000
    c.train.log_every = 100


def apply_tiny_schedule(c: ml_collections.ConfigDict) -> None:
    """Smoke tests only: a few steps of a tiny network on a few episodes."""
    c.network.width = 16
    c.train.num_steps = 4
    c.train.batch_size = 8
    c.train.log_every = 2
    c.train.checkpoint_every = 2
    c.train.eval_every = 0
    c.eval.num_episodes = 2
    c.data.num_episodes = 4
    c.data.replicas = 2
    if c.agent == "ibc":
        c.langevin.num_iterations = 2
        c.inference.num_action_samples = 8
