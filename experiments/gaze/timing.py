"""When a policy's shifts happen against the human's, from runs already evaluated (NumPy).

    python -m experiments.gaze.timing 'runs/gaze/ibc-*/*/evals/*' [--fraction=0.5]
        [--corpus_dir=data/gaze/corpus]

Each argument is an evaluation directory of `experiments.gaze.run` (a glob is expanded):
its `eval.json` names the design, agent and cell, `rollouts.npz` holds the paths. One line per
(design, agent, training seed, stride, episodes per cell, extra corpora), averaged over folds,
then over facilitator types as the tables are: the mean |frame error| of the half-way crossing
of start → goal against the human's (`evaluation.timing`, goals ≥ 0.15 rad away), a crossing
on the human's median frame beside it (what knowing nothing of *when* gives), the mean signed
error (+ = late) and the correlation of the two crossings. Every evaluation row carries the
same figures (`evaluation.score`); this reads them from the paths of any run directory, older
ones too.

With `--corpus_dir` (the gaze tables the cells were cut from) also when the shifts begin after
a turn of talk starts, the policy's and the human's: the rate of shift onsets in the first
second after the latest turn start (the session's turns before the episode included) over the
rate on every frame (`turn_timing.episode_turn_onsets`; 1: the turns do not time the shifts).
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np
from absl import flags

from data_prep.gaze.table import read_table
from ibc_jax import cli
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import evaluation, turn_timing

FIGURES = ("mae_frames", "constant_mae_frames", "bias_frames", "correlation")
TURN_FIGURES = ("turn_lift", "turn_lift_human")
TURN_WINDOW_S = 1.0


def define_flags() -> None:
    flags.DEFINE_float("fraction", 0.5, "the fraction of start → goal whose crossing is timed")
    flags.DEFINE_string("corpus_dir", None, "The gaze tables the evaluated cells were cut from "
                        "(e.g. data/gaze/corpus): adds the shifts' lift after turn starts.")


def session_lags(corpus_dir: str) -> dict:
    """`{session: [T] frames since its latest turn start}` (`turn_timing.lag_frames`) of every
    gaze table in `corpus_dir`."""
    paths = sorted(glob.glob(os.path.join(corpus_dir, "*.csv")))
    if not paths:
        raise UserError(f"--corpus_dir {corpus_dir!r}: no gaze tables (*.csv)")
    out = {}
    for path in paths:
        table = read_table(path)
        if table.speaking is None:
            raise UserError(f"{path}: no 'speaking' column: the turn lift needs speech")
        out[table.name] = turn_timing.lag_frames(table.speaking)
    return out


def turn_lifts(z, lags: dict, where: str) -> dict:
    """`{turn_lift, turn_lift_human}` of rollouts `z` (pred, true, session, start, fps): the
    onset rate in the first `TURN_WINDOW_S` after a turn start over the rate on every frame."""
    missing = sorted({str(n) for n in z["session"]} - set(lags))
    if missing:
        raise UserError(f"{where}: session(s) {', '.join(missing[:3])} are not in --corpus_dir")
    k = np.arange(z["pred"].shape[1])
    ep_lags = np.stack([lags[str(n)][s + k] for n, s in zip(z["session"], z["start"],
                                                            strict=True)])
    fps = float(z["fps"])
    lift = {name: turn_timing.episode_turn_onsets(z[key], ep_lags, fps, TURN_WINDOW_S,
                                                  TURN_WINDOW_S)["lift"][0]
            for name, key in (("turn_lift", "pred"), ("turn_lift_human", "true"))}
    return {k: float(v) for k, v in lift.items()}


def load_eval(eval_dir: str, fraction: float, lags: dict | None = None) -> dict:
    """One evaluation directory → its key fields and `metrics.timing_error` figures (and, with
    `lags` from `session_lags`, `turn_lifts`)."""
    paths = {name: os.path.join(eval_dir, name) for name in ("eval.json", "rollouts.npz")}
    for path in paths.values():
        if not os.path.isfile(path):
            raise UserError(f"{eval_dir}: no {os.path.basename(path)} (not a finished "
                            "evaluation directory of experiments.gaze.run)")
    with open(paths["eval.json"]) as f:
        row = json.load(f)
    missing = [k for k in ("design", "agent", "facilitator_type", "fold") if k not in row]
    if missing:
        raise UserError(f"{paths['eval.json']}: missing field(s) {', '.join(missing)}")
    # The training seed and stride (the schedule) from the cell's record, the episodes asked
    # for (0 = every held-out episode) from the evaluation's.
    seed = stride = asked = None
    extra = ""
    cell = os.path.dirname(os.path.dirname(os.path.normpath(eval_dir)))
    if os.path.isfile(os.path.join(cell, "operative_config.json")):
        with open(os.path.join(cell, "operative_config.json")) as f:
            config = json.load(f)
        seed = config.get("train", {}).get("seed")
        stride = config.get("data", {}).get("stride")
        extra = ",".join(sorted(config.get("data", {}).get("extra_corpora", {}), key=int))
    if os.path.isfile(os.path.join(eval_dir, "eval_record.json")):
        with open(os.path.join(eval_dir, "eval_record.json")) as f:
            asked = json.load(f).get("eval", {}).get("episodes")
    with np.load(paths["rollouts.npz"]) as z:
        timing = {k.removeprefix("timing_"): v for k, v in
                  evaluation.timing(z["pred"], z["true"], z["goal"], fraction).items()}
        if lags is not None:
            timing.update(turn_lifts(z, lags, paths["rollouts.npz"]))
    timed = timing.pop("episodes")
    return {"design": row["design"], "agent": row["agent"], "seed": seed, "stride": stride,
            "asked": asked, "extra": extra, "facilitator_type": row["facilitator_type"], "fold": row["fold"],
            "timed": int(timed), **timing}


def summarise(evals: list[dict]) -> list[dict]:
    """Per (design, agent, seed, stride, episodes asked per cell): each figure averaged over
    folds, then over types."""
    groups = {}
    for e in evals:
        key = (e["design"], e["agent"], e["seed"], e["stride"], e["asked"], e.get("extra", ""))
        groups.setdefault(key, []).append(e)
    out = []
    for (design, agent, seed, stride, asked, extra), es in sorted(groups.items(), key=str):
        per_type = {}
        for e in es:
            per_type.setdefault(e["facilitator_type"], []).append(e)
        line = {"design": design, "agent": agent, "seed": seed, "stride": stride,
                "asked": asked, "extra": extra, "cells": len(es),
                "timed": sum(e["timed"] for e in es)}
        for k in FIGURES + TURN_FIGURES:
            if all(k in e for e in es):
                line[k] = _mean([_mean([e[k] for e in v]) for v in per_type.values()])
        out.append(line)
    return out


def _mean(values) -> float:
    """The mean of the finite `values`; NaN when none is (a cell without a turn or a shift)."""
    x = np.asarray(values, float)
    return float(x[np.isfinite(x)].mean()) if np.isfinite(x).any() else float("nan")


def table(lines: list[dict], fraction: float) -> str:
    turns = bool(lines) and all("turn_lift" in ln for ln in lines)
    head = (f"| design | agent | seed | stride | per cell | cells | episodes timed | crossing of "
            f"{fraction:g}: MAE (frames) | constant's MAE | bias (frames, + late) | correlation |"
            + (f" shifts in the first {TURN_WINDOW_S:g} s after a turn: lift (human's) |"
               if turns else "") + "\n|---|---|---|---|---|---|---|---|---|---|---|"
            + ("---|" if turns else "") + "\n")
    return head + "".join(
        f"| {ln['design']}{' + seeds ' + ln['extra'] if ln.get('extra') else ''} | "
        f"{ln['agent'].upper()} | {ln['seed']} | {ln['stride']} | "
        f"{'all' if ln['asked'] == 0 else ln['asked']} | {ln['cells']} | "
        f"{ln['timed']} | {ln['mae_frames']:.2f} | {ln['constant_mae_frames']:.2f} | "
        f"{ln['bias_frames']:+.2f} | {ln['correlation']:.3f} |"
        + (f" {ln['turn_lift']:.2f} ({ln['turn_lift_human']:.2f}) |" if turns else "") + "\n"
        for ln in lines)


def main(argv):
    patterns = argv[1:]
    if not patterns:
        raise UserError("name the evaluation directories, e.g. 'runs/gaze/ibc-*/*/evals/*'")
    f = flags.FLAGS
    if not 0 < f.fraction < 1:
        raise UserError(f"--fraction must lie strictly between 0 and 1, got {f.fraction!r}")
    dirs = []
    for pattern in patterns:
        if not glob.has_magic(pattern):
            dirs.append(pattern)              # named alone: it must be a finished evaluation
            continue
        found = sorted(glob.glob(pattern))
        if not found:
            raise UserError(f"{pattern}: matches nothing")
        # A glob may catch evaluations still running (no eval.json yet): they are left out.
        dirs += [d for d in found if os.path.isfile(os.path.join(d, "eval.json"))]
    if not dirs:
        raise UserError(f"no finished evaluation among {', '.join(patterns)}")
    lags = session_lags(f.corpus_dir) if f.corpus_dir else None
    evals = [load_eval(d, f.fraction, lags) for d in dict.fromkeys(dirs)]
    print(table(summarise(evals), f.fraction), end="")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
