"""A 15-fps corpus through `make run`'s pipeline functions: table → episodes → shards → env →
metrics all run at the table's frame rate (nothing falls back to 30 fps)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_prep.gaze.simulator import CORPUS, SimConfig, simulate_session
from data_prep.gaze.table import write_table
from experiments.configs import gaze
from experiments.gaze import pipeline
from experiments.gaze.settings import TaskSettings
from ibc_jax import rollout
from ibc_jax.tasks.gaze import evaluation, metrics
from ibc_jax.tasks.gaze.design import PAPER_PROTOCOL, training_data
from ibc_jax.tasks.gaze.env import ENV, GazeParams, pd_frame, replay_policy
from ibc_jax.tasks.gaze.observation import HISTORY, ObservationLayout

LAYOUT = ObservationLayout()

FPS = 15.0


@pytest.fixture(scope="module")
def fold(tmp_path_factory):
    root = tmp_path_factory.mktemp("fps15")
    for i, (name, people, ft) in enumerate(CORPUS):
        table, _ = simulate_session(SimConfig(num_people=people, num_frames=300, fps=FPS,
                                              facilitator_type=ft), seed=i, name=name)
        write_table(table, str(root / "corpus" / f"{name}.csv"))
    c = gaze.get_config("run")
    t = c.task
    t.corpus_dir, t.data_dir = str(root / "corpus"), str(root / "tfds")
    t.runs_dir, t.results_dir = str(root / "runs"), str(root / "results")
    t.labels = "teacher"
    builder = pipeline.write_shards(TaskSettings.from_config(t))
    train_eps, test_eps = pipeline.load_fold(builder, "teacher", 0)
    return c, train_eps, test_eps


def test_episodes_and_training_pairs_carry_15_fps(fold):
    _, train_eps, test_eps = fold
    assert train_eps.fps == test_eps.fps == FPS
    # The velocity feature is the frame difference × 15 (frame 0 of an episode: the previous
    # frame's difference, not in the episode).
    np.testing.assert_allclose(train_eps.vel[:, 1:], np.diff(train_eps.fac, axis=1) * FPS,
                               atol=2e-4)
    pairs = training_data(PAPER_PROTOCOL, train_eps)[0]
    hist = pairs["observation"].reshape(len(train_eps), 49, HISTORY * LAYOUT.dim)
    np.testing.assert_allclose(LAYOUT.latest(hist, "velocity")[:, 1:],
                               np.diff(train_eps.fac, axis=1)[:, :48] * FPS, atol=2e-4)


def test_env_and_metrics_run_at_15_fps(fold):
    c, train_eps, test_eps = fold
    data, params, agent, state = pipeline.prepare_training(c.mse, train_eps, PAPER_PROTOCOL)
    assert params.fps == FPS
    # Fed the recorded actions (bounds: theirs), the PD head holds each setpoint for 1/15 s and
    # the observed velocity is the frame difference × 15; the replayed ground truth scores
    # ASM 1, R² ≈ 1.
    truth = GazeParams.create(test_eps, test_eps.actions)
    assert truth.fps == FPS
    traj, _ = rollout.make_rollout(ENV, replay_policy, HISTORY, batch_policy=True)(
        test_eps.actions.astype(np.float32), truth, jax.random.key(0))
    pos = np.concatenate([test_eps.fac[:, :1], np.asarray(traj["info"]["pos"])], axis=1)
    obs_vel = LAYOUT.get(np.asarray(traj["observation"]), "velocity")[:, 1:]
    np.testing.assert_allclose(obs_vel, np.diff(pos, axis=1)[:, :48] * FPS, rtol=1e-4, atol=1e-4)
    out = metrics.evaluate(pos, test_eps.fac, test_eps.goal, test_eps.fps)
    assert out["asm"] == 1.0 and min(out["r2_pitch"], out["r2_yaw"]) > 0.9999
    # One frame of the PD law lasts 1/15 s: a unit step settles to (1 + 20) e^-20 ≈ 4e-8
    # (a 30-fps frame would leave (1 + 10) e^-10 ≈ 5e-4).
    step, _ = pd_frame(params, jnp.zeros(2), jnp.zeros(2), jnp.ones(2))
    assert float(jnp.max(jnp.abs(1 - step))) < 1e-5
    # The pipeline's evaluation: SPARC at fs = 15 on the recorded and rolled-out profiles.
    row, pred = evaluation.evaluate_agent(agent, state, params, test_eps, seed=0)
    assert row["fps"] == FPS
    human = [metrics.sparc(np.abs(np.diff(test_eps.fac[e, :, 0])) * FPS, fs=FPS)
             for e in range(len(test_eps))]
    assert row["sparc_yaw_human"] == pytest.approx(np.nanmean(human))
    at_30 = [metrics.sparc(np.abs(np.diff(test_eps.fac[e, :, 0])) * 30.0, fs=30.0)
             for e in range(len(test_eps))]
    assert row["sparc_yaw_human"] != pytest.approx(np.nanmean(at_30))
    policy = [metrics.sparc(np.abs(np.diff(pred[e, :, 1])) * FPS, fs=FPS) for e in range(len(pred))]
    assert row["sparc_pitch"] == pytest.approx(np.nanmean(policy))
