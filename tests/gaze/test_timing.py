"""`experiments.gaze.timing`: the timing error read back from evaluation directories."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from experiments.gaze import timing
from ibc_jax.errors import UserError


def _eval_dir(root, agent_hash, cell, design, ft, fold, lag, seed=0, n=20):
    """An evaluation directory whose policy makes the human's step `lag` frames late."""
    cell_dir = os.path.join(root, f"ibc-{agent_hash}", cell)
    d = os.path.join(cell_dir, "evals", "e1")
    os.makedirs(d)
    with open(os.path.join(cell_dir, "operative_config.json"), "w") as f:
        json.dump({"train": {"seed": seed}, "data": {"stride": 10}}, f)
    with open(os.path.join(d, "eval_record.json"), "w") as f:
        json.dump({"eval": {"episodes": 256}}, f)
    with open(os.path.join(d, "eval.json"), "w") as f:
        json.dump({"design": design, "agent": "ibc", "facilitator_type": ft, "fold": fold,
                   "num_episodes": n}, f)
    onset = np.arange(n) + 10
    true = np.zeros((n, 50, 2))
    pred = np.zeros((n, 50, 2))
    goal = np.tile([0.5, 0.0], (n, 1))
    for i in range(n):
        true[i, onset[i]:] = goal[i]
        pred[i, onset[i] + lag:] = goal[i]
    np.savez(os.path.join(d, "rollouts.npz"), pred=pred, true=true, goal=goal)
    return d


def test_folds_then_types_are_averaged_and_seeds_kept_apart(tmp_path):
    root = str(tmp_path)
    dirs = [_eval_dir(root, "a", "teacher_fold0", "x", "teacher", 0, lag=2),
            _eval_dir(root, "a", "teacher_fold1", "x", "teacher", 1, lag=4),
            _eval_dir(root, "a", "musician_fold0", "x", "musician", 0, lag=9),
            _eval_dir(root, "b", "musician_fold0", "x", "musician", 0, lag=1, seed=1)]
    lines = timing.summarise([timing.load_eval(d, 0.5) for d in dirs])
    by_seed = {ln["seed"]: ln for ln in lines}
    assert by_seed[0]["cells"] == 3 and by_seed[0]["timed"] == 60
    assert by_seed[0]["mae_frames"] == pytest.approx(((2 + 4) / 2 + 9) / 2)   # folds, then types
    assert by_seed[0]["bias_frames"] == pytest.approx(6.0)
    assert by_seed[1]["mae_frames"] == pytest.approx(1.0)
    assert by_seed[0]["constant_mae_frames"] == pytest.approx(5.0)        # onsets 10 … 29
    text = timing.table(lines, 0.5)
    assert "| x | IBC | 0 | 10 | 256 | 3 | 60 | 6.00 | 5.00 | +6.00 |" in text


def test_an_unfinished_directory_is_named(tmp_path):
    d = _eval_dir(str(tmp_path), "a", "teacher_fold0", "x", "teacher", 0, lag=2)
    os.remove(os.path.join(d, "rollouts.npz"))
    with pytest.raises(UserError, match=r"e1: no rollouts.npz"):
        timing.load_eval(d, 0.5)
    out = subprocess.run([sys.executable, "-m", "experiments.gaze.timing",
                          str(tmp_path / "nothing*")], capture_output=True, text=True)
    assert out.returncode != 0 and "matches nothing" in out.stderr


def test_the_turn_lift_reads_each_episodes_lags_from_its_session(tmp_path):
    """Turns start every 60 frames of a session; the human's step comes 10 frames after the
    turn before it, the policy's 40 frames after (outside the first second at 30 fps)."""
    from data_prep.gaze.table import GazeTable, write_table
    from ibc_jax.tasks.gaze import turn_timing

    t, p = 1200, 3
    speaking = np.zeros((t, p), bool)
    for i, s in enumerate(range(0, t, 60)):
        speaking[s:s + 60, 1 + i % 2] = True
    table = GazeTable(yaw=np.zeros((t, p)), pitch=np.zeros((t, p)), valid=np.ones((t, p), bool),
                      confidence=np.ones((t, p)), fps=30.0, facilitator_person=0,
                      facilitator_type="teacher", seat_azimuths_rad=np.array([0.0, 2.0, -2.0]),
                      name="sess", speaking=speaking)
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    write_table(table, str(corpus / "sess.csv"))
    d = _eval_dir(str(tmp_path / "runs"), "a", "teacher_fold0", "x", "teacher", 0, lag=2)
    n = 12
    start = 60 * np.arange(n) + 35                        # frame 0 lies 35 frames into a turn
    k = np.arange(50)
    true = np.where((k >= 35)[None, :, None], [0.5, 0.0], 0.0) * np.ones((n, 1, 1))
    pred = np.where((k >= 5)[None, :, None], [0.5, 0.0], 0.0) * np.ones((n, 1, 1))
    np.savez(os.path.join(d, "rollouts.npz"), pred=pred, true=true, goal=true[:, -1],
             session=np.array(["sess"] * n), start=start, fps=30.0)
    lags = timing.session_lags(str(corpus))
    row = timing.load_eval(d, 0.5, lags)
    ep_lags = np.stack([lags["sess"][s + k] for s in start])
    for key, path in (("turn_lift_human", true), ("turn_lift", pred)):
        want = turn_timing.episode_turn_onsets(path, ep_lags, 30.0, 1.0, 1.0)["lift"][0]
        assert row[key] == pytest.approx(want)
    # The human's steps come 10 frames after a turn start, the policy's 40 frames after.
    assert row["turn_lift_human"] > 1.5 and row["turn_lift"] == 0.0
    line = timing.summarise([row])[0]
    assert "0.00 (" in timing.table([line], 0.5)
    with pytest.raises(UserError, match="not in --corpus_dir"):
        timing.load_eval(d, 0.5, {"other": lags["sess"]})
    with pytest.raises(UserError, match="no gaze tables"):
        timing.session_lags(str(tmp_path / "runs"))
