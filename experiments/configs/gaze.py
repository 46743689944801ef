"""The gaze task's one config: the task's settings and both agents', for one schedule.

    python -m experiments.gaze.run --config=experiments/configs/gaze.py:table \
        --config.task.stride=10 --config.ibc.train.num_steps=300

`get_config(schedule)` returns three sections chosen together by the schedule:

* `task` — corpus, shards, splits, evaluation and output directories (`experiments.gaze.
  settings.TaskSettings` validates them), and `designs`, the policy designs every run trains
  and evaluates (names of `experiments/configs/gaze_designs.py`, comma-separated: the paper's
  protocol, then the schedule's product default, `DEFAULT_DESIGNS`);
* `ibc`, `mse` — each agent and its training schedule (`ibc_jax.configs.base_config`: the
  original particle defaults, then the schedule's changes).

Schedules (CPU-sized but `original`):

* `run` (`make run`, fold 0, ≈ 10 min on 2 CPU cores): stride 25, 32 evaluation episodes per
  label; IBC 128 × 2, batch 128, 3,000 steps, 64 × 10 inference samples; MSE 128 × 2, 5,000
  steps.
* `table` (`make gaze-table`, both folds, ≈ 1 h on 2 cores): stride 10, 256 evaluation
  episodes per cell; IBC 256 × 2, batch 128, 3,000 steps, 128 × 10 inference samples; MSE
  6,000 steps.
* `original`: the original IBC hyper-parameters (256 × 2, batch 512, 100 Langevin
  iterations, 512 inference samples, 100k IBC / 50k MSE steps), a GPU schedule; the task as
  `table`.

`task.require_participants`: the episode rule of the shards
(`data_prep.gaze.windows.make_episodes`): True (the paper's) keeps an episode only when every
participant's gaze is usable on every frame (gaps of at most `max_gap` frames interpolated);
False (for real recordings) drops an episode only for a long gap in the facilitator's gaze and
zeroes and flags missing participants frame by frame.
"""

from __future__ import annotations

import ml_collections

from ibc_jax.configs import base_config

SCHEDULES = ("run", "table", "original")
# The paper's protocol, then the product default of the schedule (docs/gaze_study.md §D6–D9).
# The medoid plan (the sample whose path lies nearest the samples' mean path, its first landing
# averaged with the samples near it) needs an energy trained as `table` trains it: on `run`'s
# smaller, shorter-trained model it makes 1.25 shifts per episode where the human makes 0.97
# (amplitude W1 0.26 rad), and `decisive` (the mean of the best samples) is the default there.
DEFAULT_DESIGNS = {"run": "paper,decisive",
                   "table": "paper,decisive_medoid_mode",
                   "original": "paper,decisive_medoid_mode"}


def task_config(schedule: str) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict(dict(
        corpus_dir="data/gaze/corpus",
        num_frames=30_000,  # per simulated session, when the default corpus is built
        data_dir="data/gaze/tfds",
        scheme="paper_2fold",
        k=3,
        stride=10,
        max_gap=5,
        require_participants=True,
        folds=(0, 1),
        labels="",  # facilitator labels to run, comma-separated; "" = every label of the corpus
        eval_episodes=256,
        eval_seed=0,
        runs_dir="runs/gaze",
        designs=DEFAULT_DESIGNS[schedule],
        results_dir=f"experiments/results/gaze_{schedule}",
        # Seeds s >= 1 of more simulated corpora whose sessions every cell also trains on
        # (16 each, built in <corpus_dir>_seed<s>; the held-out sessions stay the corpus' own).
        extra_corpus_seeds=(),
    ))
    if schedule == "run":
        c.stride = 25
        c.folds = (0,)
        c.eval_episodes = 32
    return c


def agent_config(agent: str, schedule: str) -> ml_collections.ConfigDict:
    c = base_config(agent)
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


def get_config(schedule: str = "run") -> ml_collections.ConfigDict:
    schedule = schedule or "run"
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    return ml_collections.ConfigDict(dict(
        schedule=schedule, task=task_config(schedule),
        ibc=agent_config("ibc", schedule), mse=agent_config("mse", schedule)))
