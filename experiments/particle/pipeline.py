"""The particle experiment as a function (no flags): data, agent, training, evaluation, video.

`experiments/particle/train_eval.py` is its command line; `sweep.py` calls it per dimension.
"""

from __future__ import annotations

import json
import os
import time

import jax
from absl import logging

from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json, check_writable

RERUN_HINT = "use a new --tag or --add_time"


class RunDirError(UserError, FileNotFoundError):
    """`--run_dir` is not a finished train_eval run directory."""


def run_dir(root_dir: str, config_path: str, tag: str, add_time: bool) -> str:
    name = os.path.splitext(os.path.basename(config_path.split(":")[0]))[0]
    parts = [root_dir, name, tag]
    if add_time:
        parts.append(time.strftime("%Y%m%d-%H%M%S"))
    return os.path.join(*parts)


def ensure_dataset(cfg) -> None:
    from data_prep.particle import collect
    from data_prep.particle import tfds as particle_tfds

    info = os.path.join(particle_tfds.dataset_dir(cfg.dataset_path, cfg.dim), "dataset_info.json")
    if os.path.isfile(info):
        found = particle_tfds.dataset_policy(cfg.dataset_path, cfg.dim)
        wanted = collect.POLICIES[cfg.policy]
        if found is not None and found != wanted:
            raise UserError(f"{os.path.dirname(info)} holds {found!r} demonstrations, "
                             f"config.data.policy asks for {wanted!r}")
        return
    check_writable(cfg.dataset_path, "config.data.dataset_path (--dataset_path)")
    logging.info("no dataset at %s: collecting oracle demonstrations", info)
    collect.collect_dataset(cfg.dim, cfg.num_episodes, cfg.replicas, cfg.dataset_path,
                                  cfg.seed, cfg.policy)


def agent_and_normalization(config, data: dict):
    """The config's agent and the normalisation fitted on `data` windows (the agent's own
    action normaliser, `agent.action_norm`; actions live in the unit cube)."""
    from ibc_jax import configs, normalizers

    agent = configs.make_agent(config, data["observation"].shape[1], config.data.dim)
    norm = normalizers.fit_normalization(data["observation"], data["action"], 0.0, 1.0,
                                         agent.action_norm)
    return agent, norm


def check_config(config, skip_eval: bool = False) -> None:
    """`UserError` naming the first bad field of a particle experiment config."""
    from ibc_jax import configs

    configs.check_config(config)
    for name in ("dim", "sequence_length", "num_episodes", "replicas"):
        if config.data[name] < 1:
            raise UserError(f"data.{name} must be >= 1, got {config.data[name]}")
    if not skip_eval and config.eval.num_episodes < 1:
        raise UserError(f"eval.num_episodes must be >= 1 (or pass --skip_eval), got "
                        f"{config.eval.num_episodes}")


def train_eval(config, workdir: str, skip_eval: bool = False, video: bool = False,
               data_parallel: bool = False, progress: bool = True) -> dict:
    """The whole experiment; returns the summary also written to `workdir/results.json`.

    The config is checked (`check_config`, then against the run directory's earlier
    `operative_config.json`, and the batch against the dataset) before anything is written.
    """
    from ibc_jax import configs, distributed, training

    check_config(config, skip_eval)
    configs.check_rerun(workdir, config, RERUN_HINT)
    check_writable(workdir, "the run directory (--root_dir)")  # now, not after training
    # TensorFlow: imported once the config is known good.
    from data_prep.particle import tfds as particle_tfds
    from ibc_jax import rollout
    from ibc_jax.tasks.particle import env as particle

    dim, seq = config.data.dim, config.data.sequence_length
    # Several processes: the first collects the dataset, the others then read it.
    distributed.primary_first(lambda: ensure_dataset(config.data), "particle-dataset")
    data = particle_tfds.load_windows(config.data.dataset_path, dim, seq)
    agent, norm = agent_and_normalization(config, data)
    train_cfg = configs.make_train_config(config)
    training.check_data(data, train_cfg)
    os.makedirs(workdir, exist_ok=True)
    configs.write_operative_config(workdir, config, RERUN_HINT)
    state = agent.init(jax.random.key(train_cfg.seed), norm, num_examples=len(data["action"]))
    params = particle.EnvParams(dim=dim)
    eval_fn, eval_time = None, [0.0]
    if not skip_eval:
        evaluate = particle.make_evaluator(
            lambda s: rollout.agent_policy(agent, s), params, config.eval.num_episodes,
            config.eval.seed, seq)

        def eval_fn(s):
            t0 = time.time()
            out = evaluate(s)
            eval_time[0] += time.time() - t0
            logging.info("step %d eval %s (%.1f s)", int(s.step), out, time.time() - t0)
            return out
    mesh = training.data_mesh() if (data_parallel or jax.device_count() > 1) else None
    start = time.time()
    state, history = training.train(agent, state, data, train_cfg, workdir=workdir,
                                    eval_fn=eval_fn, mesh=mesh, progress=progress)
    wall = time.time() - start
    final = history[-1] if history else {}
    summary = {
        "config": config.agent, "dim": dim, "steps": int(state.step), "wall_s": round(wall, 1),
        "eval_s": round(eval_time[0], 1), "train_s": round(wall - eval_time[0], 1),
        "num_examples": int(data["action"].shape[0]), "devices": jax.device_count(),
        "eval_episodes": 0 if skip_eval else config.eval.num_episodes,
        **{k: v for k, v in final.items() if k != "step"},
    }
    if not distributed.is_primary():  # process 0 writes the results
        return summary
    if video:
        summary["video"] = write_video(agent, state, params, config, workdir)
    atomic_json(os.path.join(workdir, "results.json"), summary, sort_keys=True, allow_nan=False)
    return summary


def write_video(agent, state, params, config, workdir: str, num: int = 4) -> str:
    """`workdir/rollouts.png`: `num` evaluation episodes side by side."""
    import numpy as np

    from ibc_jax import rollout
    from ibc_jax.tasks.particle import env as particle
    from ibc_jax.tasks.particle import render

    episode, final = rollout.make_rollout(
        particle.ENV, lambda s: rollout.agent_policy(agent, s), config.data.sequence_length)(
        state, params, rollout.seed_keys(config.eval.seed, num))
    episode = jax.device_get(episode)
    obs = episode["observation"]
    images = [render.draw(obs["pos_agent"][i], obs["pos_first_goal"][i, 0],
                          obs["pos_second_goal"][i, 0]) for i in range(num)]
    path = os.path.join(workdir, "rollouts.png")
    render.write_png(path, images)
    logging.info("rollout picture %s (success %s)", path,
                 np.asarray(particle.episode_metrics(final, params)["success"]))
    return path


def load_run(run_dir: str, dataset_path: str):
    """`(config, data windows, agent, restored state)` of a finished train_eval run directory,
    the normalisation refitted on the run's oracle dataset as in training."""
    import ml_collections

    from data_prep.particle import tfds as particle_tfds
    from ibc_jax import checkpoints

    path = os.path.join(run_dir, "operative_config.json")
    if not os.path.exists(path):
        raise RunDirError(f"{path} not found: --run_dir must be a train_eval run directory")
    with open(path) as f:
        config = ml_collections.ConfigDict(json.load(f))
    dim, seq = config.data.dim, config.data.sequence_length
    data = particle_tfds.load_windows(dataset_path, dim, seq)
    agent, norm = agent_and_normalization(config, data)
    state = checkpoints.restore_latest(
        run_dir, agent.init(jax.random.key(0), norm, num_examples=len(data["action"])))
    if state is None:
        raise RunDirError(f"no checkpoint under {run_dir}/checkpoints")
    return config, data, agent, state
