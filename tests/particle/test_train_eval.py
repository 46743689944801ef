"""train_eval end to end on a tiny config: smoke run, resume-after-kill, data parallelism."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from experiments.configs import particle_ibc_langevin, particle_mse
from experiments.particle import pipeline as te
from ibc_jax import training

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("tfds"))


def tiny(module, data_dir):
    c = module.get_config("tiny")
    c.data.dataset_path = data_dir
    return c


def _params(workdir, agent_cfg):
    from ibc_jax import configs, normalizers

    obs, act = np.zeros((2, 16)), np.tile([[0.0], [1.0]], (1, 2))
    agent = configs.make_agent(agent_cfg, 16, 2)
    target = agent.init(jax.random.key(0), normalizers.fit_normalization(
        obs, act, 0, 1, "minmax" if agent_cfg.agent == "ibc" else "standard"))
    return training.restore_latest(workdir, target).params


@pytest.mark.slow
def test_smoke_with_eval_and_video(data_dir, tmp_path):
    c = tiny(particle_ibc_langevin, data_dir)
    out = te.train_eval(c, str(tmp_path / "run"), video=True, progress=False)
    assert out["steps"] == 4 and out["eval_episodes"] == 2
    assert 0.0 <= out["eval/success"] <= 1.0 and np.isfinite(out["train/loss"])
    for name in ("operative_config.json", "metrics.jsonl", "results.json", "rollouts.png"):
        assert os.path.getsize(tmp_path / "run" / name) > 0
    op = json.load(open(tmp_path / "run" / "operative_config.json"))
    assert op["network"]["width"] == 16 and op["data"]["dim"] == 2


def test_resume_after_kill_equals_uninterrupted(data_dir, tmp_path):
    c = tiny(particle_mse, data_dir)
    whole = te.train_eval(c, str(tmp_path / "whole"), skip_eval=True, progress=False)
    te.train_eval(c, str(tmp_path / "killed"), skip_eval=True, progress=False, stop_after=2)
    resumed = te.train_eval(c, str(tmp_path / "killed"), skip_eval=True, progress=False)
    assert resumed["steps"] == whole["steps"] == 4
    assert resumed["train/loss"] == whole["train/loss"]
    a, b = _params(str(tmp_path / "whole"), c), _params(str(tmp_path / "killed"), c)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_cli_two_devices_matches_one_device(data_dir, tmp_path):
    """The CLI with 2 forced host devices (data parallel) ≈ the same run on 1 device."""
    c = tiny(particle_ibc_langevin, data_dir)
    one = te.train_eval(c, str(tmp_path / "one"), skip_eval=True, progress=False)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=ROOT, TF_CPP_MIN_LOG_LEVEL="2")
    cmd = [sys.executable, "-m", "experiments.particle.train_eval", "--task=PARTICLE",
           "--config=experiments/configs/particle_ibc_langevin.py:tiny",
           f"--dataset_path={data_dir}", f"--root_dir={tmp_path}", "--tag=two", "--skip_eval",
           "--progress=false"]
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, timeout=300)
    two = json.load(open(tmp_path / "particle_ibc_langevin" / "two" / "results.json"))
    assert two["devices"] == 2 and one["devices"] == 1
    np.testing.assert_allclose(two["train/loss"], one["train/loss"], rtol=1e-4)


def test_open_loop_accuracy_splits_actions_by_oracle_target(data_dir, tmp_path):
    from experiments.particle.open_loop import accuracy, open_loop

    goals = (np.array([[0.1, 0.1], [0.1, 0.1], [0.5, 0.5]]), np.array([[0.9, 0.9]] * 3))
    target = np.array([[0.1, 0.1], [0.1, 0.1], [0.9, 0.9]])
    pred = np.array([[0.11, 0.1], [0.2, 0.1], [0.9, 0.95]])
    out = accuracy(pred, target, goals, tol=0.02)
    assert out["first"] == {"actions": 2, "within_tol": 0.5, "median_error": pytest.approx(0.055)}
    assert out["second"]["actions"] == 1 and out["second"]["within_tol"] == 0.0

    c = tiny(particle_mse, data_dir)
    te.train_eval(c, str(tmp_path / "run"), skip_eval=True, progress=False)
    res = open_loop(str(tmp_path / "run"), data_dir, num_windows=50, num_episodes=2)
    assert res["oracle_success"] == 1.0
    counts = res["training_windows"]["first"]["actions"] + res["training_windows"]["second"]["actions"]
    assert counts == 50  # every oracle action is one of the two goals
    with pytest.raises(FileNotFoundError, match="operative_config.json"):
        open_loop(str(tmp_path / "nowhere"), data_dir, 10, 1)
