"""The live facilitator's config: the task (corpus, splits, which sessions are evaluated whole),
the tick (`ibc_jax.tasks.gaze.live.LiveConfig`) and the agents (IBC and MSE *where*, the
*when* model); one schedule.

    python -m experiments.gaze.live_eval --config=experiments/configs/gaze_live.py:run

Schedules: `run` (`make live-facilitator`: every facilitator type, both folds of the paper's
scheme, one training seed; ≈ 20 min on 2 CPU cores), `table` (the same with two training seeds,
the committed results), `original` (the original IBC schedule: 100k steps, a GPU job).

The facilitator splits *when* from *where* (`live.target = "hazard"`; docs/live.md, "How the
selector was chosen"). *When*: on every tick, the probability that the human's next shift
starts now — a regression (Brier score, so its minimiser is that probability) of the
shift-start indicator on what a robot observes (`live.LIVE_LAYOUT`), drawn as a coin; the
time dwelt and the speech timers are among its inputs, so it learns the human's dwell
distribution and its reactions to turns. *Where*, when the coin fires: the landing point of
the next fixation, learned from the last `where_frames` = 6 fixation frames before each of the
human's shifts. IBC is trained with 64 uniform counter-examples (InfoNCE estimates the energy
of every target against a uniform proposal) and acts by drawing one of 512 uniform candidates
with probability softmax(−E / T), T = 0.8 — it picks one person where the human might turn to
several; MSE regresses the same landing point. Each *where* model is the ensemble of
`task.where_members` trained with their own seeds (IBC: the mean energy; MSE: the mean
prediction; `ibc_jax.agents.ensemble`): 2 in `run` (within `make live-facilitator`'s 25
minutes), 4 in `table` and `original`. The executor launches every shift of more than
`launch_rad` = 0.05 rad (smaller ones are left to the eyes) with no minimum dwell (the
hazard holds the head on a fixation as long as the human's would). The *when* model learns
from the human's frames, but live the robot's own gaze changes what it sees; its probability is
scaled by a gain fitted on the training sessions (`task.calibrate_frames` of each, run live:
two steps of gain ← gain · human shifts per minute / robot shifts per minute), and steered on
line from there (`live.rate_tau_s` = 60 s): the robot keeps launching as many shifts per
fixating tick as it needed on the training sessions, whatever the held-out conversation
(`ibc_jax.tasks.gaze.live.RateControl`; `--config.live.rate_tau_s=0` fixes the gain).

The earlier design, one proposal per tick of the fixation one frame ahead with a 0.35-s
minimum dwell, is the override `--config.live.target=fixation_ahead
--config.live.min_dwell_s=0.35 --config.live.launch_rad=0.2`.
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
        train_stride=2, calibrate_frames=9_000, runs_dir="runs/live",
        where_members=2 if schedule == "run" else 4,
        results_dir=f"experiments/results/live_{schedule}",
        clip_session="s01_teacher_6p", clip_start_s=120.0, clip_seconds=60.0,
    ))
    live = ml_collections.ConfigDict(dict(
        target="hazard", where_frames=6, lookahead_frames=1, launch_rad=0.05, min_dwell_s=0.0,
        confirm_frames=1, clip_s=4.0, face_candidates=False, rate_tau_s=60.0,
        where_frame="world"))
    ibc, mse, when = base_config("ibc"), base_config("mse"), base_config("mse")
    for agent in (ibc, mse, when):
        agent.network.width = 128
        agent.train.batch_size = 128
        agent.train.log_every = 100
        agent.train.checkpoint_every = 1000
    ibc.train.num_steps, mse.train.num_steps, when.train.num_steps = 3_000, 5_000, 3_000
    ibc.ibc.fraction_langevin = 0.0          # uniform counter-examples: a calibrated energy
    ibc.ibc.num_counter_examples = 64
    ibc.gradient_penalty.enabled = False
    ibc.inference.sampler = "uniform"
    ibc.inference.num_action_samples = 512
    ibc.inference.sample_temperature = 0.8
    if schedule == "original":
        ibc.train.num_steps, mse.train.num_steps, when.train.num_steps = 100_000, 50_000, 50_000
        for agent in (ibc, mse, when):
            agent.network.width = 256
            agent.train.batch_size = 512
            agent.train.checkpoint_every = 10_000
    return ml_collections.ConfigDict(dict(schedule=schedule, task=task, live=live, ibc=ibc,
                                          mse=mse, when=when))
