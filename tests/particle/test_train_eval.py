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
from ibc_jax import checkpoints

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
        obs, act, 0, 1, agent.action_norm))
    return checkpoints.restore_latest(workdir, target).params


@pytest.mark.slow
def test_smoke_with_eval_and_video(data_dir, tmp_path):
    c = tiny(particle_ibc_langevin, data_dir)
    c.eval.num_episodes = 3
    out = te.train_eval(c, str(tmp_path / "run"), video=True, progress=False)
    assert out["steps"] == 4 and out["eval_episodes"] == 3 and np.isfinite(out["train/loss"])
    # The reported evaluation is the restored checkpoint's, recomputed by a fresh evaluator and
    # episode by episode from a rollout of the same seeds.
    from ibc_jax import rollout
    from ibc_jax.tasks.particle import env as particle

    _, _, agent, state = te.load_run(str(tmp_path / "run"), data_dir)
    params = particle.EnvParams(dim=2)
    policy_fn = lambda s: rollout.agent_policy(agent, s)
    again = particle.make_evaluator(policy_fn, params, 3, c.eval.seed)(state)
    for k in particle.METRIC_KEYS:
        assert out[f"eval/{k}"] == pytest.approx(again[k], rel=1e-6), k
    _, final = rollout.make_rollout(particle.ENV, policy_fn)(
        state, params, rollout.seed_keys(c.eval.seed, 3))
    per_episode = particle.episode_metrics(final, params)
    assert out["eval/success"] == pytest.approx(float(np.mean(per_episode["success"])))
    assert out["eval/avg_final_dist_second_goal"] == pytest.approx(
        float(np.mean(per_episode["avg_final_dist_second_goal"])), rel=1e-6)
    results = json.load(open(tmp_path / "run" / "results.json"))
    assert results["eval/success"] == out["eval/success"] and results["steps"] == 4
    rows = [json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl")]
    assert [r["step"] for r in rows] == [2, 4] and rows[-1]["train/loss"] == out["train/loss"]
    assert rows[-1]["eval/success"] == out["eval/success"]
    import cv2

    picture = cv2.imread(str(tmp_path / "run" / "rollouts.png"))
    assert picture.shape == (256, 4 * 256, 3) and (picture < 255).any()
    op = json.load(open(tmp_path / "run" / "operative_config.json"))
    assert op["network"]["width"] == 16 and op["data"]["dim"] == 2


def test_resume_after_kill_equals_uninterrupted(data_dir, tmp_path):
    c = tiny(particle_mse, data_dir)
    whole = te.train_eval(c, str(tmp_path / "whole"), skip_eval=True, progress=False)
    killed = tiny(particle_mse, data_dir)
    killed.train.num_steps = 2  # a run killed after its step-2 checkpoint
    assert te.train_eval(killed, str(tmp_path / "killed"), skip_eval=True,
                         progress=False)["steps"] == 2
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
    with pytest.raises(te.RunDirError, match="operative_config.json"):
        open_loop(str(tmp_path / "nowhere"), data_dir, 10, 1)


def test_closed_loop_outcomes_by_hand():
    from experiments.particle.closed_loop import classify, summarize

    g1, g2 = np.array([[0.0, 0.0]] * 4), np.array([[1.0, 0.0]] * 4)
    x = lambda *v: np.stack([np.array(v), np.zeros(len(v))], axis=-1)
    pos = np.stack([x(0.5, 0.2, 0.005, 0.5),     # success: arrives at step 2, switches at 2
                    x(0.9, 0.95, 0.97, 0.99),    # aims at the second goal straight away
                    x(0.5, 0.2, 0.03, 0.02),     # stalls near the first goal, never switches
                    x(0.5, 0.2, 0.008, 0.006)])  # arrives at step 2, switches at 3, fails
    act = np.stack([x(0, 0, 1, 1), x(1, 1, 1, 1), x(0, 0, 0, 0), x(0, 0, 0, 1)])
    rows = classify(pos, act, g1, g2, success=np.array([1.0, 0.0, 0.0, 0.0]))
    assert [r["outcome"] for r in rows] == ["success", "second_goal_first", "never_switched",
                                            "late_switch"]
    assert (rows[0]["switch_step"], rows[0]["arrival_step"], rows[0]["delay"]) == (2, 2, 0)
    assert (rows[3]["switch_step"], rows[3]["arrival_step"], rows[3]["delay"]) == (3, 2, 1)
    assert rows[2]["switch_step"] is None and rows[2]["delay"] is None
    assert rows[1]["start_dist_second"] == pytest.approx(0.1)
    assert summarize(rows) == {"success": 1, "second_goal_first": 1, "never_switched": 1,
                               "late_switch": 1}


def test_closed_loop_on_a_tiny_run(data_dir, tmp_path):
    from experiments.particle.closed_loop import OUTCOMES, closed_loop, summarize

    c = tiny(particle_mse, data_dir)
    te.train_eval(c, str(tmp_path / "run"), skip_eval=True, progress=False)
    rows = closed_loop(str(tmp_path / "run"), data_dir, num_episodes=3)
    assert len(rows) == 3 and all(r["outcome"] in OUTCOMES for r in rows)
    assert sum(summarize(rows).values()) == 3
    with pytest.raises(te.RunDirError, match="operative_config.json"):
        closed_loop(str(tmp_path / "nowhere"), data_dir, 1)


def test_a_rerun_with_another_config_is_refused_and_the_record_kept(data_dir, tmp_path):
    from ibc_jax.errors import UserError

    c = tiny(particle_mse, data_dir)
    run = str(tmp_path / "run")
    te.train_eval(c, run, skip_eval=True, progress=False)
    wider = tiny(particle_mse, data_dir)
    wider.network.width = 32
    with pytest.raises(UserError, match=r"network.width: 16 -> 32.*--tag or --add_time"):
        te.train_eval(wider, run, skip_eval=True, progress=False)
    assert json.load(open(tmp_path / "run" / "operative_config.json"))["network"]["width"] == 16
    longer = tiny(particle_mse, data_dir)
    longer.train.num_steps = 6  # extending the run resumes it
    assert te.train_eval(longer, run, skip_eval=True, progress=False)["steps"] == 6
    results = json.load(open(tmp_path / "run" / "results.json"))
    assert results["steps"] == 6 and np.isfinite(results["train/loss"])


@pytest.mark.parametrize("field, value, message", [
    ("eval.num_episodes", 0, "eval.num_episodes must be >= 1"),
    ("train.batch_size", 100_000, r"train.batch_size \(100000\) is larger than the training set"),
    ("network.depth", 3, "network.depth must be an even number"),
])
def test_invalid_configs_write_nothing(data_dir, tmp_path, field, value, message):
    from ibc_jax.errors import UserError

    c = tiny(particle_ibc_langevin, data_dir)
    section, name = field.split(".")
    c[section][name] = value
    with pytest.raises(UserError, match=message):
        te.train_eval(c, str(tmp_path / "run"), progress=False)
    assert not os.path.exists(tmp_path / "run" / "operative_config.json")


def test_cli_bad_config_value_is_one_line(data_dir, tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT, TF_CPP_MIN_LOG_LEVEL="2")
    cmd = [sys.executable, "-m", "experiments.particle.train_eval", "--task=PARTICLE",
           "--config=experiments/configs/particle_ibc_langevin.py:tiny", "--config.network.depth=3",
           f"--dataset_path={data_dir}", f"--root_dir={tmp_path}", "--progress=false"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "error: network.depth must be an even number >= 2" in proc.stderr.splitlines()[-1]
    assert not os.path.exists(tmp_path / "particle_ibc_langevin" / "default")


def test_cli_root_dir_that_is_a_file_is_one_line_before_anything_runs(data_dir, tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT, TF_CPP_MIN_LOG_LEVEL="2")
    root = tmp_path / "root"
    root.write_text("a file, not a directory")
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "experiments.particle.train_eval", "--task=PARTICLE",
           "--config=experiments/configs/particle_mse.py:tiny", f"--dataset_path={data}",
           f"--root_dir={root}", "--progress=false", "--skip_eval"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: {root}") and "the run directory (--root_dir) is not " \
        "writable (Not a directory; a file stands where a directory is needed" in last, last
    assert not data.exists()  # checked before the dataset was collected


@pytest.mark.slow
def test_cli_two_jobs_on_one_run_directory(data_dir, tmp_path):
    """A second train_eval on the run directory a first one is training in stops with one line
    naming the lock file and the first's PID, touching nothing; killed, the first resumes."""
    import time

    env = dict(os.environ, PYTHONPATH=ROOT, TF_CPP_MIN_LOG_LEVEL="2")
    cmd = [sys.executable, "-m", "experiments.particle.train_eval", "--task=PARTICLE",
           "--config=experiments/configs/particle_mse.py:tiny", f"--dataset_path={data_dir}",
           f"--root_dir={tmp_path}", "--progress=false", "--skip_eval",
           "--config.train.num_steps=100000000", "--config.train.checkpoint_every=100"]
    workdir = tmp_path / "particle_mse" / "default"
    first = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 240
        while not (workdir / "checkpoints").is_dir() or not checkpoints.has_checkpoint(str(workdir)):
            assert first.poll() is None and time.time() < deadline, first.stderr.read()
            time.sleep(0.5)
        rows = open(workdir / "metrics.jsonl").read().count("\n")
        second = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                                timeout=300)
        assert second.returncode == 2 and "Traceback" not in second.stderr, second.stderr
        assert second.stderr.strip().splitlines()[-1].startswith(
            f"error: {workdir / '.lock'}: the training run in {workdir} is in use by another "
            f"job (PID {first.pid})")
        assert first.poll() is None  # the first goes on
        log = open(workdir / "metrics.jsonl").read().splitlines()
        steps = [json.loads(line)["step"] for line in log if line.strip().endswith("}")]
        assert len(steps) >= rows and steps == sorted(set(steps))  # no duplicated row
    finally:
        first.kill()
        first.wait()
