"""The training loop shared by every experiment (purejaxrl style: steps scanned under `jit`).

The training set lives in device memory as `{"observation": [N, obs_dim], "action": [N, act_dim]}`.
Each step draws its batch with replacement from a key that depends only on `(seed, step)`, so a
run killed and resumed from a checkpoint continues with exactly the results it would have had.
Steps run `log_every` at a time in one jitted `lax.scan`; between chunks the host logs, evaluates
and checkpoints (orbax). With several devices the batch is sharded along a `data` mesh axis and
the parameters are replicated; XLA inserts the gradient all-reduce.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ibc_jax.agents.common import AgentState
from ibc_jax.io import atomic_write


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Schedule of one run, in optimiser steps."""

    num_steps: int = 10_000
    batch_size: int = 512
    seed: int = 0
    log_every: int = 100
    checkpoint_every: int = 1_000
    eval_every: int = 0  # 0: evaluate only at the end
    max_checkpoints: int = 2

    def __post_init__(self):
        for name in ("num_steps", "batch_size", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("checkpoint_every", "eval_every"):
            value = getattr(self, name)
            if value < 0 or (value and value % self.log_every):
                raise ValueError(
                    f"train.{name} ({value}) must be 0 or a multiple of train.log_every "
                    f"({self.log_every})"
                )


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh named `data` over `devices` (default: all visible devices)."""
    return Mesh(np.asarray(devices if devices is not None else jax.devices()), ("data",))


@functools.lru_cache(maxsize=64)
def make_train_chunk(agent, batch_size: int, num_steps: int, mesh: Mesh | None = None):
    """`chunk(state, data, key) -> (state, mean metrics)`: `num_steps` steps in one `lax.scan`.

    Cached on its (hashable) arguments, so runs of the same agent share one compilation.
    """
    if mesh is not None and batch_size % mesh.size:
        raise ValueError(f"train.batch_size ({batch_size}) must divide by the {mesh.size} devices")
    batch_sharding = NamedSharding(mesh, PartitionSpec("data")) if mesh is not None else None

    def chunk(state: AgentState, data: dict, key: jax.Array):
        size = jax.tree_util.tree_leaves(data)[0].shape[0]

        def body(state, _):
            k_batch, k_step = jax.random.split(jax.random.fold_in(key, state.step))
            idx = jax.random.randint(k_batch, (batch_size,), 0, size)
            batch = jax.tree_util.tree_map(lambda x: x[idx], data)
            batch["index"] = idx  # rows of the training set, for per-example sampler state
            if batch_sharding is not None:
                batch = jax.lax.with_sharding_constraint(batch, batch_sharding)
            return agent.train_step(state, batch, k_step)

        state, metrics = jax.lax.scan(body, state, None, length=num_steps)
        return state, jax.tree_util.tree_map(jnp.mean, metrics)

    return jax.jit(chunk, donate_argnums=0)


class _MetricsLog:
    """`metrics.jsonl` plus TensorBoard; rows past a resumed step are dropped first."""

    def __init__(self, workdir: str | None, resume_step: int):
        self.path = os.path.join(workdir, "metrics.jsonl") if workdir else None
        self.writer = None
        if workdir is None:
            return
        if os.path.exists(self.path):
            with open(self.path) as f:
                rows = [r for r in (json.loads(line) for line in f if line.strip())
                        if r["step"] <= resume_step]
            atomic_write(self.path, lambda f: f.writelines(json.dumps(r) + "\n" for r in rows))
        try:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(os.path.join(workdir, "tensorboard"))
        except ImportError:  # TensorBoard is optional; metrics.jsonl is always written.
            self.writer = None

    def write(self, step: int, metrics: dict[str, float]) -> None:
        if self.path is None:
            return
        with open(self.path, "a") as f:
            f.write(json.dumps({"step": step, **metrics}) + "\n")
        if self.writer is not None:
            for name, value in metrics.items():
                self.writer.add_scalar(name, value, step)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def checkpoint_manager(workdir: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(workdir, "checkpoints")),
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
    )


def restore_latest(workdir: str, target: AgentState) -> AgentState | None:
    """The newest checkpoint under `workdir/checkpoints`, restored onto `target`'s structure."""
    if not os.path.isdir(os.path.join(workdir, "checkpoints")):
        return None
    with checkpoint_manager(workdir) as mngr:
        step = mngr.latest_step()
        if step is None:
            return None
        return mngr.restore(step, args=ocp.args.StandardRestore(target))


def train(
    agent,
    state: AgentState,
    data: dict[str, Any],
    cfg: TrainConfig,
    workdir: str | None = None,
    eval_fn: Callable[[AgentState], dict[str, float]] | None = None,
    mesh: Mesh | None = None,
    progress: bool = True,
    stop_after: int | None = None,
) -> tuple[AgentState, list[dict]]:
    """Trains `state` to `cfg.num_steps`, resuming from `workdir`'s last checkpoint if any.

    `data`: the in-memory training set (numpy or jax arrays, equal leading dimension).
    `eval_fn(state) -> metrics` runs every `cfg.eval_every` steps and at the end.
    `stop_after`: stop (after checkpointing) once this many steps have been taken, as a kill
    would; used to test resumption. Returns the final state and the logged rows.
    """
    sizes = {k: int(np.shape(v)[0]) for k, v in data.items()}
    if len(set(sizes.values())) != 1 or min(sizes.values()) == 0:
        raise ValueError(f"training data fields must share a non-zero length, got {sizes}")
    chains = state.sampler_state.get("chains") if isinstance(state.sampler_state, dict) else None
    if chains is not None and chains.shape[0] != min(sizes.values()):
        raise ValueError(f"the state's persistent chains cover {chains.shape[0]} examples, the "
                         f"training data has {min(sizes.values())}: init the agent with "
                         "num_examples equal to the training set size")
    mngr = checkpoint_manager(workdir, cfg.max_checkpoints) if workdir else None
    if mngr is not None and mngr.latest_step() is not None:
        state = mngr.restore(mngr.latest_step(), args=ocp.args.StandardRestore(state))
    # The chunks donate the state's buffers: work on a copy so the caller's arrays survive.
    state = jax.tree_util.tree_map(jnp.array, state)
    if mesh is not None:
        replicated = NamedSharding(mesh, PartitionSpec())
        state = jax.device_put(state, replicated)
        data = jax.device_put(data, replicated)
    else:
        data = jax.device_put(data)
    start = int(state.step)
    log = _MetricsLog(workdir, start)
    key = jax.random.key(cfg.seed)
    history: list[dict] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.num_steps, initial=start, unit="step", dynamic_ncols=True)
    step = start
    end = cfg.num_steps if stop_after is None else min(cfg.num_steps, stop_after)
    try:
        while step < end:
            n = min(cfg.log_every - step % cfg.log_every, end - step)
            state, metrics = make_train_chunk(agent, cfg.batch_size, n, mesh)(state, data, key)
            step += n
            row = {f"train/{k}": float(v) for k, v in metrics.items()}
            if eval_fn is not None and (
                step == cfg.num_steps or (cfg.eval_every and step % cfg.eval_every == 0)
            ):
                row.update({f"eval/{k}": float(v) for k, v in eval_fn(state).items()})
            log.write(step, row)
            history.append({"step": step, **row})
            if mngr is not None and (
                step == end or (cfg.checkpoint_every and step % cfg.checkpoint_every == 0)
            ):
                mngr.save(step, args=ocp.args.StandardSave(state))
            if bar is not None:
                bar.update(n)
                bar.set_postfix(loss=f"{row.get('train/loss', float('nan')):.4f}")
    finally:
        if bar is not None:
            bar.close()
        if mngr is not None:
            mngr.wait_until_finished()
            mngr.close()
        log.close()
    return state, history
