"""Shared part of the gaze-task agent configs (`gaze_ibc.py`, `gaze_mse.py`): the agent and its
training schedule. The task's settings (corpus, shards, evaluation) are in `gaze.py`.

Schedules (the `get_config` argument, e.g. `experiments/configs/gaze_ibc.py:run`):

* `original`: the original particle hyper-parameters unchanged (256 x 2, batch 512, 100
  Langevin iterations, 512 inference samples, 100k / 50k steps): a GPU schedule.
* `table` (`make gaze-table`, CPU, roughly an hour or more on 2 cores): 256 x 2, batch 128,
  10 Langevin iterations, 3,000 IBC / 6,000 MSE steps, 128 inference samples x 10 Langevin
  iterations.
* `run` (`make run`, CPU, fits in 20 minutes on 2 cores): 128 x 2, batch 128, 10 Langevin
  iterations, 3,000 IBC / 5,000 MSE steps, 64 inference samples x 10 Langevin iterations.
"""

from __future__ import annotations

import ml_collections

from ibc_jax.configs import base_config

SCHEDULES = ("original", "table", "run")


def agent_config(agent: str, schedule: str) -> ml_collections.ConfigDict:
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    c = base_config(agent)
    c.schedule = schedule
    c.train.log_every = 100
    c.train.checkpoint_every = 500
    c.train.num_steps = 100_000 if agent == "ibc" else 50_000
    if schedule == "original":
        c.train.checkpoint_every = 10_000
        return c
    c.train.batch_size = 128
    if schedule == "table":
        c.train.num_steps = 3_000 if agent == "ibc" else 6_000
        if agent == "ibc":
            c.langevin.num_iterations = 10
            c.inference.num_action_samples = 128
    else:  # run
        c.network.width = 128
        c.train.num_steps = 3_000 if agent == "ibc" else 5_000
        if agent == "ibc":
            c.langevin.num_iterations = 10
            c.inference.num_action_samples = 64
    return c
