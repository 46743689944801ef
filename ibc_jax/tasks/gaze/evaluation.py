"""The gaze task's evaluator: closed-loop rollouts of a policy on held-out episodes, scored
with every metric of `metrics`, beside the scripted baselines on the same episodes.

`score(pred, eps)` is the one place a trajectory `[E, 50, 2]` becomes a row of figures: the
paper's (ASM, R², SPARC per episode and joined), the human-likeness ones (dwell times, shift
amplitudes, shifts per episode against the human's; the fraction of participant speech spent
looking at a speaker, when the episodes carry speech and face directions) and the context of
the episodes (their number, the mean distance from start to goal, fps).
"""

from __future__ import annotations

import jax
import numpy as np

from ibc_jax.tasks.gaze import baselines, metrics
from ibc_jax.tasks.gaze.design import PAPER_PROTOCOL, GazeDesign
from ibc_jax.tasks.gaze.env import GazeParams, make_rollouts
from ibc_jax.tasks.gaze.episodes import Episodes
from ibc_jax.tasks.gaze.policy import design_policy


def score(pred: np.ndarray, eps: Episodes) -> dict:
    """Every figure of the trajectory `pred [E, 50, 2]` (rad) against the recorded `eps`."""
    pred = np.asarray(pred, float)
    out = metrics.evaluate(pred, eps.fac, eps.goal, eps.fps)
    speaking = None if eps.speaking is None or eps.faces is None else eps.speaking[:, :, 1:]
    out.update(metrics.human_likeness(pred, eps.fac, eps.fps, eps.faces, eps.mask, speaking))
    out.update(timing(pred, eps.fac, eps.goal))
    out.update({"goal_distance": float(np.mean(np.linalg.norm(eps.goal - eps.fac[:, 0],
                                                              axis=-1))),
                "fps": eps.fps})
    return out


def timing(pred: np.ndarray, true: np.ndarray, goal: np.ndarray, fraction: float = 0.5) -> dict:
    """`metrics.timing_error` of `pred` against `true` `[E, 50, 2]` (rad) as row fields
    `timing_episodes`, `timing_mae_frames`, `timing_constant_mae_frames`, `timing_bias_frames`,
    `timing_correlation`."""
    return {f"timing_{k}": v for k, v in
            metrics.timing_error(pred, true, goal, fraction).items()}


def crossing_frames(traj: np.ndarray, goal: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """`[E]` the frame on which `traj [E, K, 2]` covers `fraction` of its start → `goal [E, 2]`
    (`metrics.crossing_frame`: what `timing` compares; K where it never does)."""
    return metrics.crossing_frame(traj, goal, fraction)


# The start → goal distance (rad) from which `timing` compares an episode's crossings.
TIMING_MIN_AMPLITUDE = metrics.TIMING_MIN_AMPLITUDE


def baseline_rows(eps: Episodes, names=baselines.REPORTED) -> dict[str, dict]:
    """`{name: score(...)}` of the scripted baselines `names` on `eps`."""
    return {name: score(path, eps) for name, path in baseline_paths(eps, names).items()}


def baseline_paths(eps: Episodes, names=baselines.REPORTED) -> dict[str, np.ndarray]:
    """`{name: [E, 50, 2]}` the scripted baselines' trajectories on `eps` (rad)."""
    return {name: baselines.BASELINES[name](eps.fac) for name in names}


def r2_on_frames(pred: np.ndarray, true: np.ndarray, weights) -> dict:
    """`{"r2_pitch", "r2_yaw"}` of `pred` against `true` (`[E, F, 2]` rad, on F frames of the
    episodes, the first frame 0) with per-frame `weights [F]` (`metrics.r2`)."""
    return {"r2_pitch": metrics.r2(pred[..., 1], true[..., 1], weights),
            "r2_yaw": metrics.r2(pred[..., 0], true[..., 0], weights)}


def rollout_agent(agent, state, params: GazeParams, eps: Episodes, seed: int,
                  design: GazeDesign = PAPER_PROTOCOL, onset_model=None) -> np.ndarray:
    """`[E, 50, 2]`: closed-loop rollouts of `agent` (its `state`) under `design` on `eps`, at
    their frame rate (which must be the training data's, `params.fps`), executed by the servo
    of `design.servo_omega`; one jitted scan over the steps, the episodes batched;
    `onset_model` (`onset.OnsetModel`) for `design.onset_threshold`."""
    params = params.with_episodes(eps).replace(servo_omega=float(design.servo_omega))
    rollouts = make_rollouts(lambda s: design_policy(design, agent, s[0], float(params.fps),
                                                     s[1]))
    pred, _ = rollouts((state, onset_model), params, jax.random.key(seed))
    return np.asarray(pred)


def evaluate_agent(agent, state, params: GazeParams, eps: Episodes, seed: int,
                   design: GazeDesign = PAPER_PROTOCOL, onset_model=None
                   ) -> tuple[dict, np.ndarray]:
    """`(score row, predicted [E, 50, 2])` of `agent` rolled out under `design` on `eps`."""
    pred = rollout_agent(agent, state, params, eps, seed, design, onset_model)
    return score(pred, eps), pred
