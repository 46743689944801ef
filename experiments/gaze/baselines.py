"""Scripted reference policies on the evaluation episodes: what knowing only the start and the
goal buys (docs/gaze.md §11).

    python -m experiments.gaze.baselines --gaze_config=experiments/configs/gaze.py:run \
        --gaze_config.folds=0,1

For every (type, fold) cell of the gaze config, on the same seeded evaluation subset as the
agents: *hold* (never move), *jump* (at the goal from frame 1), a *ramp* from start to goal, a
*min-jerk* movement start → goal over the whole episode, and *one shift at frame 25* (what a
mode-seeking policy that knows start and goal but not the shift time would do). Prints one
Markdown line per (policy, fold), averaged over types: ASM, R² pitch / yaw, SPARC pitch / yaw,
dwell-time and shift-amplitude Wasserstein-1.
"""

from __future__ import annotations

import numpy as np
from absl import flags

from ibc_jax import cli


def policies(fac: np.ndarray) -> dict:
    """`{name: trajectory [E, K, 2]}` from the recorded `fac [E, K, 2]` (start and goal only)."""
    k = fac.shape[1]
    x0, goal = fac[:, :1], fac[:, -1:]
    tt = np.linspace(0, 1, k)[None, :, None]
    return {
        "hold": np.repeat(x0, k, 1),
        "jump at frame 1": np.concatenate([x0, np.repeat(goal, k - 1, 1)], 1),
        "ramp start → goal": x0 + (goal - x0) * tt,
        "min-jerk start → goal over the episode": x0 + (goal - x0) * (
            tt ** 3 * (10 - 15 * tt + 6 * tt ** 2)),
        "one shift at frame 25 (a mode)": np.where(tt < 0.5, x0, goal),
    }


def main(_):
    from data_prep.gaze.tfds import cells
    from experiments.gaze import pipeline
    from ibc_jax.tasks.gaze import metrics

    g = flags.FLAGS.gaze_config
    builder = pipeline.write_shards(g)
    out = {}
    for ft, fold in cells(builder):
        if ft not in g.types or fold not in g.folds:
            continue
        _, test = pipeline.load_fold(builder, ft, fold)
        sel = pipeline.eval_subset(test, g.eval_episodes, g.eval_seed)
        for name, traj in policies(sel.fac).items():
            m = metrics.evaluate(traj, sel.fac, sel.goal, sel.fps)
            h = metrics.human_likeness(traj, sel.fac, sel.fps)
            out.setdefault((name, fold), []).append(
                [m["asm"], m["r2_pitch"], m["r2_yaw"], m["sparc_pitch"], m["sparc_yaw"],
                 h["dwell_w1_s"], h["shift_amp_w1_rad"]])
    print("| policy | fold | ASM | R² pitch | R² yaw | SPARC pitch | SPARC yaw | dwell W1 s | "
          "shift W1 rad |\n|---|---|---|---|---|---|---|---|---|")
    for (name, fold), rows in out.items():
        with np.errstate(all="ignore"):
            mean = np.nanmean(np.array(rows, float), 0)
        print(f"| {name} | {fold} | " + " | ".join(
            "–" if not np.isfinite(x) else f"{x:.2f}" for x in mean) + " |")


def define_flags() -> None:
    """Defined only when run as a script (importing the module defines no flags)."""
    cli.define_config_file("gaze_config", "experiments/configs/gaze.py:run",
                           "Gaze task config (corpus, shards, evaluation).")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
