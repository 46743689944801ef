"""Shared part of the gaze-task configs: data, evaluation and the three schedules.

Schedules (the `get_config` argument, e.g. `experiments/configs/gaze_ibc.py:run`):

* `original`: the original particle hyper-parameters unchanged (256 x 2, batch 512, 100
  Langevin iterations, 512 inference samples, 100k / 50k steps): a GPU schedule.
* `table` (`make gaze-table`, CPU, roughly an hour or more on 2 cores): every fold of the
  paper's scheme, stride 10, 256 x 2, batch 128, 10 Langevin iterations, 3,000 IBC / 6,000 MSE
  steps, 128 inference samples x 10 Langevin iterations, 64 evaluation episodes per (type, fold).
* `run` (`make run`, CPU, fits in 20 minutes on 2 cores): fold 0 only, stride 25, 128 x 2,
  batch 128, 10 Langevin iterations, 3,000 IBC / 5,000 MSE steps, 64 inference samples x 10
  Langevin iterations, 32 evaluation episodes per type.
"""

from __future__ import annotations

import ml_collections

from ibc_jax.configs import base_config

SCHEDULES = ("original", "table", "run")


def gaze_config(agent: str, schedule: str) -> ml_collections.ConfigDict:
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    c = base_config()
    c.agent = agent
    c.schedule = schedule
    c.gaze = ml_collections.ConfigDict(dict(
        corpus_dir="data/gaze/corpus",
        num_frames=30_000,
        data_dir="data/gaze/tfds",
        scheme="paper_2fold",
        k=3,
        stride=10,
        max_gap=5,
        folds=(0, 1),
        types=("teacher", "music_teacher", "musician"),
        eval_episodes=64,
        eval_seed=0,
        runs_dir="runs/gaze",
        time_to_go=False,  # ablation (not the paper's observation): append (49 - k) / 49
        results_dir="experiments/results/gaze_table",
    ))
    c.train.log_every = 100
    c.train.checkpoint_every = 500
    if agent == "mse":
        c.network.dropout_rate = 0.1
        c.train.num_steps = 50_000
    else:
        c.train.num_steps = 100_000
    if schedule == "original":
        c.gaze.results_dir = "experiments/results/gaze_original"
        c.train.checkpoint_every = 10_000
        return c
    if schedule == "table":
        c.train.batch_size = 128
        c.train.num_steps = 3_000 if agent == "ibc" else 6_000
        c.langevin.num_iterations = 10
        c.inference.num_action_samples = 128
    else:  # run
        c.gaze.stride = 25
        c.gaze.folds = (0,)
        c.gaze.eval_episodes = 32
        c.gaze.results_dir = "experiments/results/gaze_run"
        c.network.width = 128
        c.train.batch_size = 128
        c.train.num_steps = 3_000 if agent == "ibc" else 5_000
        c.langevin.num_iterations = 10
        c.inference.num_action_samples = 64
    return c
