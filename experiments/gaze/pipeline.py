"""The gaze task end to end, as functions the absl scripts call.

corpus (gaze tables) → TFDS shards (one split per facilitator type × fold × train/test) →
in-memory training pairs → `ibc_jax.training.train` → closed-loop rollouts in the gaze env on
held-out sessions → ASM / R² / SPARC → tables and plots.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import time

import jax
import ml_collections
import numpy as np

from data_prep.episodes import Episodes, training_pairs
from ibc_jax import metrics
from ibc_jax.configs import (
    check_config,
    check_rerun,
    make_agent,
    make_train_config,
    write_operative_config,
)
from ibc_jax.envs.gaze import EpisodeData, GazeParams, make_rollout
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json, undefined_to_null
from ibc_jax.normalizers import fit_normalization
from ibc_jax.training import check_data, train

# Run directories are named by the config's hash, so another config never lands in one; if the
# recorded config differs anyway (a hand-edited file), the directory is not reused.
RERUN_HINT = "delete the run directory to retrain it"


def check_gaze_config(config) -> None:
    """`UserError` naming the first bad field of a gaze config (agent, schedule, evaluation)."""
    check_config(config)
    if config.gaze.eval_episodes < 1:
        raise UserError(f"gaze.eval_episodes must be >= 1, got {config.gaze.eval_episodes}")


def json_row(row: dict) -> dict:
    """`row` for strict JSON: undefined metrics (NaN: e.g. SPARC of a motionless profile, R²
    of a constant one, see `ibc_jax.metrics`) become null, listed under `null_metrics`."""
    out, names = undefined_to_null(row)
    if names:
        out["null_metrics"] = {"names": names, "note": "undefined for these episodes (NaN)"}
    return out


def config_tag(config: ml_collections.ConfigDict) -> str:
    """`<schedule>-<hash>`: runs of different configurations never share a workdir."""
    text = json.dumps(config.to_dict(), sort_keys=True, default=str)
    return f"{config.schedule}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"


def corpus_fingerprint(corpus_dir: str) -> str:
    """Short hash of the corpus' table names, sizes and sidecars: shards of another corpus
    (e.g. one rebuilt with another seed) are never reused."""
    h = hashlib.sha1()
    for path in sorted(glob.glob(os.path.join(corpus_dir, "*.csv"))):
        h.update(os.path.basename(path).encode())
        h.update(str(os.path.getsize(path)).encode())
        meta = path[:-4] + ".meta.json"
        if os.path.exists(meta):
            with open(meta, "rb") as f:
                h.update(f.read())
    return h.hexdigest()[:8]


def shard_config(config):
    from ibc_jax.data.gaze_tfds import GazeConfig

    g = config.gaze
    name = f"{g.scheme}_s{g.stride}_g{g.max_gap}" + (
        "" if tuple(g.folds) == (0, 1) else "_f" + "".join(map(str, g.folds))) + (
        f"_c{corpus_fingerprint(g.corpus_dir)}")
    return GazeConfig(name=name, scheme=g.scheme, k=g.k, stride=g.stride, max_gap=g.max_gap,
                      folds=tuple(g.folds))


def write_shards(config):
    """Builds the corpus' shards for `config` (no-op if present); returns the TFDS builder."""
    from ibc_jax.data.gaze_tfds import build

    corpus = config.gaze.corpus_dir
    if not glob.glob(os.path.join(corpus, "*.csv")):
        raise UserError(f"config.gaze.corpus_dir {corpus!r}: no gaze tables (*.csv) there "
                        f"({'missing directory' if not os.path.isdir(corpus) else 'empty'}); "
                        "build one with `python -m experiments.gaze.build_corpus` or `make run`")
    return build(config.gaze.data_dir, config.gaze.corpus_dir, shard_config(config))


def load_fold(builder, facilitator_type: str, fold: int) -> tuple[Episodes, Episodes]:
    from data_prep.splits import split_name
    from ibc_jax.data.gaze_tfds import load_split

    return (load_split(builder, split_name(facilitator_type, fold, "train")),
            load_split(builder, split_name(facilitator_type, fold, "test")))


def eval_subset(eps: Episodes, n: int, seed: int) -> Episodes:
    """At most `n` episodes, drawn without replacement (seeded), in recording order."""
    if len(eps) <= n:
        return eps
    idx = np.sort(np.random.default_rng(seed).choice(len(eps), n, replace=False))
    return eps.take(idx)


def prepare_training(config, train_eps: Episodes):
    """Training pairs (shuffled, seeded), env params from the data's action range, agent, state."""
    time_feature = bool(config.gaze.get("time_to_go", False))
    data = training_pairs(train_eps, time_feature)
    perm = np.random.default_rng(config.train.seed).permutation(len(data["action"]))
    data = {k: v[perm] for k, v in data.items()}
    params = GazeParams.from_actions(data["action"], time_feature=time_feature)
    agent = make_agent(config, data["observation"].shape[1], 2)
    norm = fit_normalization(
        data["observation"], data["action"], np.asarray(params.action_low),
        np.asarray(params.action_high), action_norm="minmax" if config.agent == "ibc"
        else "standard")
    state = agent.init(jax.random.key(config.train.seed), norm, num_examples=len(data["action"]))
    return data, params, agent, state


def evaluate_policy(agent, state, params, eps: Episodes, seed: int, fps: float = 30.0):
    """Closed-loop rollouts of `agent` on `eps`; returns `(metrics, predicted [E, 50, 2])`."""
    rollout = make_rollout(agent.act)
    pred, _ = rollout(state, params, EpisodeData.from_episodes(eps), jax.random.key(seed))
    pred = np.asarray(pred)
    out = metrics.evaluate(pred, eps.fac, eps.goal, fps)
    # Context: a policy that never moves (its ASM = episodes whose goal is the start already).
    hold = metrics.evaluate(np.repeat(eps.fac[:, :1], eps.fac.shape[1], axis=1), eps.fac,
                            eps.goal, fps)
    out.update({"hold_asm": hold["asm"], "hold_asm_reached": hold["asm_reached"],
                "hold_r2_pitch": hold["r2_pitch"],
                "hold_r2_yaw": hold["r2_yaw"],
                "goal_distance": float(np.mean(np.linalg.norm(eps.goal - eps.fac[:, 0], axis=-1)))})
    return out, pred


def train_eval(config, builder, facilitator_type: str, fold: int, progress: bool = True) -> dict:
    """Trains one agent on one (type, fold) and evaluates it on the held-out sessions.

    Writes `<runs_dir>/<tag>/<agent>/<type>_fold<f>/` (checkpoints, metrics.jsonl, eval.json,
    rollouts.npz); returns the evaluation row.
    """
    g = config.gaze
    check_gaze_config(config)
    workdir = os.path.join(g.runs_dir, config_tag(config), config.agent,
                           f"{facilitator_type}_fold{fold}")
    check_rerun(workdir, config, RERUN_HINT)
    train_eps, test_eps = load_fold(builder, facilitator_type, fold)
    data, params, agent, state = prepare_training(config, train_eps)
    train_cfg = make_train_config(config)
    check_data(data, train_cfg)
    os.makedirs(workdir, exist_ok=True)
    write_operative_config(workdir, config, RERUN_HINT)
    t0 = time.time()
    state, history = train(agent, state, data, train_cfg, workdir=workdir, progress=progress)
    train_s = time.time() - t0
    sel = eval_subset(test_eps, g.eval_episodes, g.eval_seed)
    t0 = time.time()
    row, pred = evaluate_policy(agent, state, params, sel, g.eval_seed)
    row.update({
        "agent": config.agent, "facilitator_type": facilitator_type, "fold": fold,
        "train_sessions": sorted(set(train_eps.session)),
        "test_sessions": sorted(set(test_eps.session)),
        "train_pairs": int(len(data["action"])), "train_steps": int(state.step),
        "train_s": round(train_s, 1), "eval_s": round(time.time() - t0, 1),
        "final_loss": history[-1].get("train/loss") if history else None,
        "workdir": workdir,
    })
    atomic_json(os.path.join(workdir, "eval.json"), json_row(row), default=float, allow_nan=False)
    tmp = os.path.join(workdir, "rollouts.tmp.npz")
    np.savez(tmp, pred=pred, true=sel.fac, goal=sel.goal, session=sel.session.astype(str),
             start=sel.start)
    os.replace(tmp, os.path.join(workdir, "rollouts.npz"))
    return row


