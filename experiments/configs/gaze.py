"""The gaze task's settings: corpus, shards, splits, evaluation and output directories, in one
place for every agent of a run; `get_config("run" | "table" | "original")`.

    python -m experiments.gaze.run --gaze_config=experiments/configs/gaze.py:run \
        --ibc_config=experiments/configs/gaze_ibc.py:run --mse_config=...

Schedules (the agents' schedules are in experiments/configs/gaze_common.py):

* `original`: stride 10, both folds of the paper's scheme, 256 evaluation episodes per
  (type, fold) (64 give R² to about ±0.05 between evaluation seeds, docs/gaze.md §11), results
  in `experiments/results/gaze_original`.
* `table` (`make gaze-table`): the same, results in `experiments/results/gaze_table`.
* `run` (`make run`): fold 0 only, stride 25, 32 evaluation episodes per type, results in
  `experiments/results/gaze_run`.

`designs`: the policy designs each run trains and evaluates, for IBC and MSE alike, as names
of `experiments/configs/gaze_designs.py` (action representation, chunks, cues, agent
overrides), comma-separated; the first is the paper's protocol, the second the default design.

`require_participants`: the episode rule of the shards (`data_prep.gaze.episodes.make_episodes`).
True (default) is the paper's: every participant's gaze on every frame (gaps of at most
`max_gap` frames interpolated). False is the lenient rule for real recordings: only a long gap
in the facilitator's gaze drops an episode; a participant missing beyond `max_gap` is zeroed and
flagged 0 on those frames. The two kinds of shards never share a directory (`_lenient` in the
shard config's name) nor a run directory.
"""

from __future__ import annotations

import ml_collections

from data_prep.gaze.table import FACILITATOR_TYPES

SCHEDULES = ("original", "table", "run")
# The paper's protocol, then the default design (the design study, docs/gaze.md §11).
DEFAULT_DESIGNS = "paper,goal_offset_chunk_openloop_sharp_s02_coherent_mean16_servo20"


def get_config(schedule: str = "run") -> ml_collections.ConfigDict:
    schedule = schedule or "run"
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    c = ml_collections.ConfigDict(dict(
        schedule=schedule,
        corpus_dir="data/gaze/corpus",
        num_frames=30_000,  # per simulated session, when the default corpus is built
        data_dir="data/gaze/tfds",
        scheme="paper_2fold",
        k=3,
        stride=10,
        max_gap=5,
        require_participants=True,
        folds=(0, 1),
        types=FACILITATOR_TYPES,
        eval_episodes=256,
        eval_seed=0,
        runs_dir="runs/gaze",
        designs=DEFAULT_DESIGNS,
        results_dir="experiments/results/gaze_table",
    ))
    if schedule == "original":
        c.results_dir = "experiments/results/gaze_original"
    elif schedule == "run":
        c.stride = 25
        c.folds = (0,)
        c.eval_episodes = 32
        c.results_dir = "experiments/results/gaze_run"
    return c
