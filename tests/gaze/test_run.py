"""End to end on a tiny corpus: corpus → shards → IBC + MSE → tables and plots (slow: jit)."""

import os

import numpy as np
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


ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_cli_missing_corpus_is_one_line(tmp_path):
    import subprocess
    import sys

    corpus = str(tmp_path / "no_corpus")
    env = dict(os.environ, PYTHONPATH=ROOT, TF_CPP_MIN_LOG_LEVEL="2")
    cmd = [sys.executable, "-m", "experiments.gaze.train_eval",
           "--config=experiments/configs/gaze_ibc.py:run", f"--config.gaze.corpus_dir={corpus}",
           f"--config.gaze.data_dir={tmp_path / 'tfds'}", f"--config.gaze.runs_dir={tmp_path}"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: config.gaze.corpus_dir") and corpus in last, last


def test_undefined_metrics_are_null_in_json_rows():
    import json

    from experiments.gaze.pipeline import json_row

    row = json_row({"asm": np.float32(0.5), "sparc_yaw": float("nan"), "r2": [1.0, np.inf],
                    "agent": "ibc"})
    text = json.dumps(row, allow_nan=False)
    assert json.loads(text)["sparc_yaw"] is None and row["r2"] == [1.0, None]
    assert row["asm"] == 0.5 and row["null_metrics"]["names"] == ["sparc_yaw", "r2[1]"]
    assert json_row({"asm": 1.0}) == {"asm": 1.0}


def test_tables_read_null_metrics_as_undefined():
    from experiments.gaze.tables import aggregate

    rows = [{"agent": "ibc", "facilitator_type": "teacher", "num_episodes": 2, "asm": 1.0,
             "sparc_yaw": None}, {"agent": "ibc", "facilitator_type": "teacher",
                                  "num_episodes": 2, "asm": 0.5, "sparc_yaw": -3.0}]
    out = aggregate(rows)[("ibc", "teacher")]
    assert out["asm"] == 0.75 and np.isnan(out["sparc_yaw"])
