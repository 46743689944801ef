"""The training loop shared by every experiment (purejaxrl style: steps scanned under `jit`).

The training set lives in device memory as `{"observation": [N, obs_dim], "action": [N, act_dim]}`.
Each step draws its batch with replacement from a key that depends only on `(seed, step)`, so a
run killed and resumed from a checkpoint continues with exactly the results it would have had.
Steps run `log_every` at a time in one jitted `lax.scan`; between chunks the host logs, evaluates
and checkpoints (orbax). With several devices the batch is sharded along a `data` mesh axis and
the parameters are replicated; XLA inserts the gradient all-reduce. The devices may be those of
several processes (`ibc_jax.distributed`): every process then holds the same training set, draws
the same batch indices and computes its devices' share of the batch; process 0 alone writes the
logs, orbax writes each checkpoint once, and `train` returns this process' replica.

Non-finite values never reach a checkpoint or a log: each chunk also returns whether its mean
loss and every state value are finite, and a run that diverges stops with `TrainingDiverged`.
A checkpoint that cannot be read, or restores non-finite values, is named in a warning and the
next older one is used (`ibc_jax.checkpoints`: `CheckpointError` when none is good).

One job at a time per run directory: `train` holds `workdir/.lock` (`ibc_jax.io.lock`; a second
job gets a `LockedError` naming it and the holder's PID) and, under it, removes what a killed
job left (unfinished orbax `*.orbax-checkpoint-tmp*` steps, temp files). `metrics.jsonl` is cut
back to the restored step (`ibc_jax.metrics_log`); a torn last line (a crash mid-write) is
dropped with a warning, a corrupt line before it is a `UserError` naming the file and line.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ibc_jax import checkpoints, distributed
from ibc_jax.agents.common import AgentState
from ibc_jax.errors import UserError
from ibc_jax.io import lock, remove_litter
from ibc_jax.metrics_log import MetricsLog

LOCK_FILE = ".lock"  # in the run directory
MAX_BATCH_SIZE = 1 << 20  # examples per step; more would not fit a machine's memory


class TrainingDiverged(UserError):
    """The loss or the training state became NaN / inf."""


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
                raise UserError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.batch_size > MAX_BATCH_SIZE:
            raise UserError(f"train.batch_size must be <= {MAX_BATCH_SIZE}, got "
                            f"{self.batch_size}")
        if self.max_checkpoints < 1:
            raise UserError(f"train.max_checkpoints must be >= 1, got {self.max_checkpoints}")
        for name in ("checkpoint_every", "eval_every"):
            value = getattr(self, name)
            if value < 0 or (value and value % self.log_every):
                raise UserError(
                    f"train.{name} ({value}) must be 0 or a multiple of train.log_every "
                    f"({self.log_every})"
                )


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh named `data` over `devices` (default: all visible devices)."""
    return Mesh(np.asarray(devices if devices is not None else jax.devices()), ("data",))


@functools.lru_cache(maxsize=64)
def make_train_chunk(agent, batch_size: int, num_steps: int, mesh: Mesh | None = None):
    """`chunk(state, data, key) -> (state, mean metrics, finite)`: `num_steps` steps in one
    `lax.scan`; `finite` (bool scalar) is whether the mean loss and every float of the new state
    are finite.

    Cached on its (hashable) arguments, so runs of the same agent share one compilation.
    """
    if mesh is not None and batch_size % mesh.size:
        raise UserError(f"train.batch_size ({batch_size}) must divide by the {mesh.size} devices")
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
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        finite = checkpoints.all_finite(state)
        if "loss" in metrics:
            finite = finite & jnp.isfinite(metrics["loss"])
        return state, metrics, finite

    return jax.jit(chunk, donate_argnums=0)


def check_data(data: dict[str, Any], cfg: TrainConfig) -> int:
    """The number of training examples; `UserError` if the fields' lengths differ, are zero, or
    are smaller than `train.batch_size`."""
    sizes = {k: int(np.shape(v)[0]) for k, v in data.items()}
    if not sizes or len(set(sizes.values())) != 1 or min(sizes.values()) == 0:
        raise UserError(f"training data fields must share a non-zero length, got {sizes}")
    size = min(sizes.values())
    if cfg.batch_size > size:
        raise UserError(f"train.batch_size ({cfg.batch_size}) is larger than the training set "
                        f"({size} examples): lower train.batch_size or collect more data")
    return size


class _Progress:
    """Training progress: a tqdm bar on a terminal; elsewhere (a log file, CI) or without tqdm,
    one plain line per tenth of the run (steps, loss, steps/s)."""

    def __init__(self, total: int, start: int):
        self.total, self.start, self.step, self.t0 = total, start, start, time.time()
        self.next_line = start
        self.bar = None
        if sys.stderr.isatty():
            try:
                from tqdm.auto import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, initial=start, unit="step", dynamic_ncols=True)

    def update(self, n: int, loss: float) -> None:
        self.step += n
        if self.bar is not None:
            self.bar.update(n)
            self.bar.set_postfix(loss=f"{loss:.4f}")
        elif self.step >= self.next_line or self.step == self.total:
            rate = (self.step - self.start) / max(time.time() - self.t0, 1e-9)
            print(f"    step {self.step}/{self.total}  loss {loss:.4f}  {rate:.1f} steps/s",
                  file=sys.stderr, flush=True)
            self.next_line = self.step + max(self.total // 10, 1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def train(
    agent,
    state: AgentState,
    data: dict[str, Any],
    cfg: TrainConfig,
    workdir: str | None = None,
    eval_fn: Callable[[AgentState], dict[str, float]] | None = None,
    mesh: Mesh | None = None,
    progress: bool = True,
) -> tuple[AgentState, list[dict]]:
    """Trains `state` to `cfg.num_steps`, resuming from `workdir`'s last checkpoint if any.

    `data`: the in-memory training set (numpy or jax arrays, equal leading dimension).
    `eval_fn(state) -> metrics` runs every `cfg.eval_every` steps and at the end. The last
    step is always checkpointed, so a run continued with a larger `cfg.num_steps` resumes
    where this one ended, exactly as if it had not stopped. Returns the final state and the
    logged rows.

    Unusable checkpoints are moved to `workdir/bad_checkpoints/` and training resumes from the
    newest good one (`CheckpointError` if none is). `TrainingDiverged` when a chunk's mean loss
    or the state is not finite; that chunk is neither logged nor saved. The run holds
    `workdir/.lock` throughout (`LockedError` when another job holds it; over several
    processes the primary holds it, each other process `.lock.<process index>`).
    """
    check_data(data, cfg)
    if workdir is None:
        return _train(agent, state, data, cfg, None, eval_fn, mesh, progress)
    # One job over several processes holds one lock per process: the primary's `.lock` keeps
    # any other job out, the others' `.lock.<process>` keep them from blocking their primary.
    primary = distributed.is_primary()
    name = LOCK_FILE if primary else f"{LOCK_FILE}.{distributed.process_index()}"
    with lock(os.path.join(workdir, name), f"the training run in {workdir}"):
        # Under the lock no other job writes here: what is unfinished was left by a killed one
        # (the primary clears it, before the checkpoint manager's first barrier).
        if primary:
            remove_litter(os.path.join(workdir, "checkpoints"), ("*.orbax-checkpoint-tmp*",),
                          "a killed training job")
            remove_litter(workdir, ("*.tmp-*",), "a killed training job")
        return _train(agent, state, data, cfg, workdir, eval_fn, mesh, progress)


def _train(agent, state, data, cfg, workdir, eval_fn, mesh, progress):
    chains = state.sampler_state.get("chains") if isinstance(state.sampler_state, dict) else None
    if chains is not None and chains.shape[0] != len(jax.tree_util.tree_leaves(data)[0]):
        raise UserError(f"the state's persistent chains cover {chains.shape[0]} examples, the "
                        f"training data has {len(jax.tree_util.tree_leaves(data)[0])}: init the "
                        "agent with num_examples equal to the training set size")
    # Over several processes every array is one global array (each process passes its same
    # copy), also the restore target, so that orbax restores onto the global sharding.
    multi = distributed.spans_processes(mesh)
    if multi:
        state = distributed.global_replicated(state, mesh)
    mngr = checkpoints.checkpoint_manager(workdir, cfg.max_checkpoints) if workdir else None
    if mngr is not None:
        try:
            restored, bad = checkpoints.restore_good(mngr, state)
        except BaseException:
            mngr.close()
            raise
        checkpoints.set_aside(mngr, workdir, bad)
        state = state if restored is None else restored
    if multi:
        data = distributed.global_replicated(data, mesh)
    else:
        # The chunks donate the state's buffers: work on a copy so the caller's arrays survive.
        state = jax.tree_util.tree_map(jnp.array, state)
        if mesh is not None:
            replicated = NamedSharding(mesh, PartitionSpec())
            state = jax.device_put(state, replicated)
            data = jax.device_put(data, replicated)
        else:
            data = jax.device_put(data)
    start = int(state.step)
    primary = distributed.is_primary()
    log = MetricsLog(workdir if primary else None, start)
    key = jax.random.key(cfg.seed)
    if multi:
        key = distributed.global_replicated(key, mesh)
    history: list[dict] = []
    bar = _Progress(cfg.num_steps, start) if progress and primary else None
    step = start
    end = cfg.num_steps
    try:
        while step < end:
            n = min(cfg.log_every - step % cfg.log_every, end - step)
            state, metrics, finite = make_train_chunk(agent, cfg.batch_size, n, mesh)(
                state, data, key)
            step += n
            row = {f"train/{k}": float(v) for k, v in metrics.items()}
            if not bool(finite):
                last = mngr.latest_step() if mngr is not None else None
                raise TrainingDiverged(
                    f"training diverged in steps {step - n + 1}-{step}: train/loss is "
                    f"{row.get('train/loss')} and the state is NaN/inf (nothing saved for it; "
                    + (f"last checkpoint: step {last} in {mngr.directory}" if last is not None
                       else "no checkpoint") + "); lower optimizer.learning_rate (in a new run directory)")
            if eval_fn is not None and (
                step == cfg.num_steps or (cfg.eval_every and step % cfg.eval_every == 0)
            ):
                evaluated = eval_fn(distributed.local_replica(state) if multi else state)
                row.update({f"eval/{k}": float(v) for k, v in evaluated.items()})
            log.write(step, row)
            history.append({"step": step, **row})
            if mngr is not None and (
                step == end or (cfg.checkpoint_every and step % cfg.checkpoint_every == 0)
            ):
                checkpoints.save(mngr, step, state)
            if bar is not None:
                bar.update(n, row.get("train/loss", float("nan")))
    finally:
        if bar is not None:
            bar.close()
        if mngr is not None:
            try:
                checkpoints.save(mngr, step, None)
            finally:
                mngr.close()
        log.close()
    return (distributed.local_replica(state) if multi else state), history
