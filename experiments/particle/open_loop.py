"""Open-loop accuracy of a trained particle policy: does it copy the oracle where the oracle went?

    python -m experiments.particle.open_loop --run_dir=runs/particle_ibc_langevin/<tag> \
        --dataset_path=data/tfds --num_windows=1000 --num_episodes=8

Prints, for training windows and for the steps of oracle rollouts in the evaluation env, the
fraction of the policy's actions within `--tolerance` (∞-norm) of the oracle's, split by the
oracle's target (first / second goal). High open-loop accuracy with low closed-loop success means
the policy drifts off the demonstrations (compounding error), not that data and env disagree.
"""

from __future__ import annotations

import jax
import numpy as np
from absl import flags

from experiments.particle.pipeline import load_run
from ibc_jax import cli, rollout
from ibc_jax.tasks.particle import env as particle

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_string("run_dir", None,
                        "A train_eval run directory (operative_config.json, checkpoints).")
    flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir of the oracle dataset.")
    flags.DEFINE_integer("num_windows", 1000, "Training windows to check.")
    flags.DEFINE_integer("num_episodes", 8, "Oracle rollouts in the evaluation env to check.")
    flags.DEFINE_float("tolerance", 0.02, "Action tolerance (∞-norm, env units).")
    flags.mark_flag_as_required("run_dir")


def accuracy(pred: np.ndarray, target: np.ndarray, goals: tuple, tol: float) -> dict:
    """Per oracle target (`first`, `second` goal): action count, fraction within `tol`, median error."""
    err = np.abs(pred - target).max(axis=1)
    out = {}
    for label, goal in zip(("first", "second"), goals, strict=True):
        mask = np.abs(target - goal).max(axis=1) < 1e-6
        out[label] = {"actions": int(mask.sum()),
                      "within_tol": float(np.mean(err[mask] < tol)) if mask.any() else float("nan"),
                      "median_error": float(np.median(err[mask])) if mask.any() else float("nan")}
    return out


def open_loop(run_dir: str, dataset_path: str, num_windows: int, num_episodes: int,
              tol: float = 0.02) -> dict:
    """Open-loop accuracy of the run's last checkpoint on training windows and oracle rollouts."""
    config, data, agent, state = load_run(run_dir, dataset_path)
    dim, seq = config.data.dim, config.data.sequence_length
    act = jax.jit(jax.vmap(agent.act, in_axes=(None, 0, 0)))
    obs_dim = 4 * dim  # flat layout: pos_agent, pos_first_goal, pos_second_goal, vel_agent

    def check(histories, actions, seed):
        pred = np.asarray(act(state, histories, jax.random.split(jax.random.key(seed), len(histories))))
        current = histories[:, (seq - 1) * obs_dim:]
        return accuracy(pred, actions, (current[:, dim:2 * dim], current[:, 2 * dim:3 * dim]), tol)

    n = min(num_windows, len(data["action"]))
    idx = np.random.default_rng(0).choice(len(data["action"]), n, replace=False)
    params = particle.EnvParams(dim=dim)
    run = rollout.make_rollout(particle.ENV, lambda _: particle.oracle_policy(), seq)
    episodes, final = run(None, params, rollout.seed_keys(config.eval.seed, num_episodes))
    metrics = particle.episode_metrics(final, params)
    return {
        "training_windows": check(data["observation"][idx], data["action"][idx], 1),
        "oracle_rollouts": check(np.asarray(episodes["history"]).reshape(-1, seq * obs_dim),
                                 np.asarray(episodes["action"]).reshape(-1, dim), 2),
        "oracle_success": float(np.mean(metrics["success"])),
    }


def main(argv):
    del argv
    out = open_loop(FLAGS.run_dir, FLAGS.dataset_path, FLAGS.num_windows, FLAGS.num_episodes,
                    FLAGS.tolerance)
    print(f"oracle success in the evaluation env: {out['oracle_success']:.0%}")
    for states in ("training_windows", "oracle_rollouts"):
        for target, r in out[states].items():
            print(f"{states:18s} target {target:6s} goal: {r['actions']:5d} actions, "
                  f"{r['within_tol']:6.1%} within {FLAGS.tolerance}, median error {r['median_error']:.4f}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
