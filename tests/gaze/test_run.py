"""End to end on a tiny corpus: corpus → shards → IBC + MSE → tables and plots (slow: jit)."""

import os

import pytest

from experiments.configs.gaze_ibc import get_config as ibc_config
from experiments.configs.gaze_mse import get_config as mse_config
from experiments.gaze.run import run


@pytest.mark.slow
def test_run_end_to_end(tmp_path):
    configs = []
    for get in (ibc_config, mse_config):
        c = get("run")
        c.gaze.corpus_dir = str(tmp_path / "corpus")
        c.gaze.data_dir = str(tmp_path / "tfds")
        c.gaze.runs_dir = str(tmp_path / "runs")
        c.gaze.results_dir = str(tmp_path / "results")
        c.gaze.num_frames = 450
        c.gaze.eval_episodes = 4
        c.gaze.types = ("teacher",)
        c.train.num_steps = 20
        c.train.log_every = 10
        c.train.checkpoint_every = 10
        c.langevin.num_iterations = 2
        c.inference.num_action_samples = 8
        configs.append(c)
    out = run(*configs, progress=False)
    assert [(r["agent"], r["facilitator_type"], r["fold"]) for r in out["rows"]] == [
        ("ibc", "teacher", 0), ("mse", "teacher", 0)]
    for r in out["rows"]:
        assert r["train_steps"] == 20 and r["num_episodes"] == 4
        assert 0.0 <= r["asm"] <= 1.0
        assert not set(r["train_sessions"]) & set(r["test_sessions"])
    res = tmp_path / "results"
    assert "Table 1" in (res / "tables.md").read_text()
    assert os.path.exists(res / "trajectories_teacher_fold0.png")
    assert (res / "tables.csv").read_text().startswith("table,facilitator_type")
