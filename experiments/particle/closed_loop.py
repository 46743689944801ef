"""How a trained particle policy succeeds or fails in closed loop, episode by episode.

    python -m experiments.particle.closed_loop --run_dir=ibc_logs/particle_ibc_dfo/dim_2 \
        --dataset_path=data/tfds --num_episodes=50

Rolls the run's last checkpoint out on the evaluation episodes (the same seeds as `train_eval`)
and sorts every episode into one of:

* `success` — the env's success (both goals within 0.05, ending at the second);
* `second_goal_first` — the policy aimed at the second goal before coming within 0.05 of the first;
* `never_switched` — it never aimed at the second goal;
* `late_switch` — it reached the first goal, switched, and still failed; the delay is counted from
  the first step within the oracle's switching distance (0.01) of the first goal.

"Aims at" = the setpoint is nearer that goal than the other. Prints the counts and, per failure,
the start distances and the switch timing.
"""

from __future__ import annotations

import numpy as np
from absl import flags

from experiments.particle.pipeline import load_run
from ibc_jax import cli, rollout
from ibc_jax.tasks.particle import env as particle

OUTCOMES = ("success", "second_goal_first", "never_switched", "late_switch")


def classify(pos: np.ndarray, action: np.ndarray, first_goal: np.ndarray, second_goal: np.ndarray,
             success: np.ndarray, goal_distance: float = 0.05,
             switch_distance: float = particle.ORACLE_THRESHOLD) -> list[dict]:
    """`pos`, `action` `[E, T, N]` (the position each action was chosen at), goals `[E, N]`,
    `success [E]` → one dict per episode: `outcome`, `switch_step` (first step aiming at the
    second goal, or None), `arrival_step` (first step within `switch_distance` of the first
    goal, or None), `delay` (switch − arrival, or None), start distances to both goals."""
    d1 = np.linalg.norm(pos - first_goal[:, None], axis=-1)
    aims_second = (np.linalg.norm(action - second_goal[:, None], axis=-1)
                   < np.linalg.norm(action - first_goal[:, None], axis=-1))
    rows = []
    for e in range(len(pos)):
        switch = int(np.argmax(aims_second[e])) if aims_second[e].any() else None
        near = np.flatnonzero(d1[e] < switch_distance)
        arrival = int(near[0]) if near.size else None
        if success[e] > 0.5:
            outcome = "success"
        elif switch is None:
            outcome = "never_switched"
        elif d1[e, :switch + 1].min() >= goal_distance:
            outcome = "second_goal_first"
        else:
            outcome = "late_switch"
        rows.append({
            "outcome": outcome, "switch_step": switch, "arrival_step": arrival,
            "delay": None if switch is None or arrival is None else switch - arrival,
            "start_dist_first": float(d1[e, 0]),
            "start_dist_second": float(np.linalg.norm(pos[e, 0] - second_goal[e])),
        })
    return rows


def closed_loop(run_dir: str, dataset_path: str, num_episodes: int) -> list[dict]:
    """Per-episode outcomes of the run's last checkpoint on `num_episodes` evaluation episodes."""
    config, _, agent, state = load_run(run_dir, dataset_path)
    params = particle.EnvParams(dim=config.data.dim)
    run = rollout.make_rollout(particle.ENV, lambda s: rollout.agent_policy(agent, s),
                               config.data.sequence_length)
    episodes, final = run(state, params, rollout.seed_keys(config.eval.seed, num_episodes))
    success = np.asarray(particle.episode_metrics(final, params)["success"])
    obs = {k: np.asarray(v) for k, v in episodes["observation"].items()}
    return classify(obs["pos_agent"], np.asarray(episodes["action"]), obs["pos_first_goal"][:, 0],
                    obs["pos_second_goal"][:, 0], success, goal_distance=params.goal_distance)


def summarize(rows: list[dict]) -> dict:
    """`{outcome: count}` over episodes, every outcome present."""
    return {o: sum(r["outcome"] == o for r in rows) for o in OUTCOMES}


def define_flags() -> None:
    """Defined only when run as a script: importing this module defines no flag."""
    flags.DEFINE_string("run_dir", None, "A train_eval run directory (operative_config.json, "
                        "checkpoints).")
    flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir of the run's oracle dataset.")
    flags.DEFINE_integer("num_episodes", 50, "Evaluation episodes (seeds as in train_eval).")
    flags.mark_flag_as_required("run_dir")


def main(argv):
    del argv
    f = flags.FLAGS
    rows = closed_loop(f.run_dir, f.dataset_path, f.num_episodes)
    counts = summarize(rows)
    print(" ".join(f"{k}: {v}/{len(rows)}" for k, v in counts.items()))
    for i, r in enumerate(rows):
        if r["outcome"] != "success":
            print(f"episode {i:3d} {r['outcome']:17s} start dist first/second "
                  f"{r['start_dist_first']:.3f}/{r['start_dist_second']:.3f} "
                  f"arrival {r['arrival_step']} switch {r['switch_step']} delay {r['delay']}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
