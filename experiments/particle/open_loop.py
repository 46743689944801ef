"""Open-loop accuracy of a trained particle policy: does it copy the oracle where the oracle went?

    python -m experiments.particle.open_loop --run_dir=runs/particle_ibc_langevin/<tag> \
        --dataset_path=data/tfds --num_windows=1000 --num_episodes=8

Prints, for training windows and for the steps of oracle rollouts in the evaluation env, the
fraction of the policy's actions within `--tolerance` (∞-norm) of the oracle's, split by the
oracle's target (first / second goal). High open-loop accuracy with low closed-loop success means
the policy drifts off the demonstrations (compounding error), not that data and env disagree.
"""

from __future__ import annotations

import json
import os

import jax
import ml_collections
import numpy as np
from absl import app, flags

from ibc_jax import configs, normalizers, training
from ibc_jax.data import particle_tfds
from ibc_jax.envs import particle, rollout

flags.DEFINE_string("run_dir", None, "A train_eval run directory (operative_config.json, checkpoints).")
flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir of the oracle dataset.")
flags.DEFINE_integer("num_windows", 1000, "Training windows to check.")
flags.DEFINE_integer("num_episodes", 8, "Oracle rollouts in the evaluation env to check.")
flags.DEFINE_float("tolerance", 0.02, "Action tolerance (∞-norm, env units).")
flags.mark_flag_as_required("run_dir")
FLAGS = flags.FLAGS


def report(name: str, pred: np.ndarray, target: np.ndarray, goals: tuple, tol: float) -> None:
    err = np.abs(pred - target).max(axis=1)
    for label, goal in zip(("first goal", "second goal"), goals, strict=True):
        mask = np.abs(target - goal).max(axis=1) < 1e-6
        if mask.any():
            print(f"{name:28s} target {label:11s}: {mask.sum():5d} actions, "
                  f"{np.mean(err[mask] < tol):6.1%} within {tol}, median error {np.median(err[mask]):.4f}")


def main(argv):
    del argv
    path = os.path.join(FLAGS.run_dir, "operative_config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} not found: --run_dir must be a train_eval run directory")
    with open(path) as f:
        config = ml_collections.ConfigDict(json.load(f))
    dim, seq = config.data.dim, config.data.sequence_length
    data = particle_tfds.load_windows(FLAGS.dataset_path, dim, seq)
    action_norm = "minmax" if config.agent == "ibc" else "standard"
    norm = normalizers.fit_normalization(data["observation"], data["action"], 0.0, 1.0, action_norm)
    agent = configs.make_agent(config, data["observation"].shape[1], dim)
    state = training.restore_latest(FLAGS.run_dir, agent.init(jax.random.key(0), norm))
    if state is None:
        raise FileNotFoundError(f"no checkpoint under {FLAGS.run_dir}/checkpoints")
    act = jax.jit(jax.vmap(agent.act, in_axes=(None, 0, 0)))
    obs_dim = 4 * dim  # flat layout: pos_agent, pos_first_goal, pos_second_goal, vel_agent

    def check(name, histories, actions, seed):
        pred = np.asarray(act(state, histories, jax.random.split(jax.random.key(seed), len(histories))))
        current = histories[:, (seq - 1) * obs_dim:]
        report(name, pred, actions, (current[:, dim:2 * dim], current[:, 2 * dim:3 * dim]),
               FLAGS.tolerance)

    idx = np.random.default_rng(0).choice(len(data["action"]), FLAGS.num_windows, replace=False)
    check("training windows", data["observation"][idx], data["action"][idx], 1)
    params = particle.EnvParams(dim=dim)
    episodes, metrics = jax.jit(lambda: rollout.rollouts(
        rollout.oracle_policy(), config.eval.seed, FLAGS.num_episodes, params, seq))()
    print(f"oracle success in the evaluation env: {float(np.mean(metrics['success'])):.0%}")
    check("oracle rollouts (eval env)", np.asarray(episodes["history"]).reshape(-1, seq * obs_dim),
          np.asarray(episodes["action"]).reshape(-1, dim), 2)


if __name__ == "__main__":
    app.run(main)
