"""The live facilitator's config: the task (corpus, splits, which sessions are evaluated whole),
the tick (`ibc_jax.tasks.gaze.live.LiveConfig`) and the selector agents; one schedule.

    python -m experiments.gaze.live_eval --config=experiments/configs/gaze_live.py:run

Schedules: `run` (`make live-facilitator`: every facilitator type, both folds of the paper's
scheme, one training seed; ≈ 20 min on 2 CPU cores), `table` (the same with two training seeds,
the committed results), `original` (the original IBC schedule: 100k steps, a GPU job).

The selectors learn, from what a robot observes on each frame (`live.LIVE_LAYOUT`), where the
human facilitator's gaze is one frame later — the landing point of the fixation it is then in
(`live.target = "fixation_ahead"`; the study of docs/live.md chose it over `next_fixation`).
IBC is trained with 64 uniform counter-examples (InfoNCE estimates the energy of every target
against a uniform proposal) and acts by drawing one of 512 uniform candidates with
probability softmax(−E / T), T = 0.8: a stochastic policy that shifts about as often, and to
whom, the human did in the same situation; a shift needs 0.35 s of dwell since the last one.
MSE regresses the same target.
"""

from __future__ import annotations

import ml_collections

from ibc_jax.configs import base_config

SCHEDULES = ("run", "table", "original")


def get_config(schedule: str = "run") -> ml_collections.ConfigDict:
    schedule = schedule or "run"
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    task = ml_collections.ConfigDict(dict(
        corpus_dir="data/gaze/corpus", num_frames=30_000, scheme="paper_2fold", k=3,
        folds=(0, 1), labels="", seeds=(0,) if schedule == "run" else (0, 1),
        train_stride=2, runs_dir="runs/live", results_dir=f"experiments/results/live_{schedule}",
        clip_session="s01_teacher_6p", clip_start_s=120.0, clip_seconds=60.0,
    ))
    live = ml_collections.ConfigDict(dict(
        target="fixation_ahead", lookahead_frames=1, launch_rad=0.2, min_dwell_s=0.35,
        confirm_frames=1, clip_s=4.0))
    ibc, mse = base_config("ibc"), base_config("mse")
    for agent in (ibc, mse):
        agent.network.width = 128
        agent.train.batch_size = 128
        agent.train.log_every = 100
        agent.train.checkpoint_every = 1000
    ibc.train.num_steps, mse.train.num_steps = 3_000, 5_000
    ibc.ibc.fraction_langevin = 0.0          # uniform counter-examples: a calibrated energy
    ibc.ibc.num_counter_examples = 64
    ibc.gradient_penalty.enabled = False
    ibc.inference.sampler = "uniform"
    ibc.inference.num_action_samples = 512
    ibc.inference.sample_temperature = 0.8
    if schedule == "original":
        ibc.train.num_steps, mse.train.num_steps = 100_000, 50_000
        for agent in (ibc, mse):
            agent.network.width = 256
            agent.train.batch_size = 512
            agent.train.checkpoint_every = 10_000
    return ml_collections.ConfigDict(dict(schedule=schedule, task=task, live=live, ibc=ibc,
                                          mse=mse))
