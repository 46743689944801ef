"""A run directory's orbax checkpoints: `workdir/checkpoints/<step>/`, restored with care.

`restore_good` takes the newest checkpoint that reads back whole and holds finite values; a
checkpoint that cannot be read (a bad byte range or checksum, another state structure) or
restores NaN / inf is named in a warning and the next older one is tried (`CheckpointError`
when none is good). `set_aside` moves the bad ones to `workdir/bad_checkpoints/` before training
saves those steps again; `save` turns a file-system error (disk full, read-only) into one line
naming the checkpoint directory. Over several processes (`ibc_jax.distributed`) the primary
moves files and the others wait at a barrier.
"""

from __future__ import annotations

import glob
import os

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
from absl import logging

from ibc_jax import distributed
from ibc_jax.agents.common import AgentState
from ibc_jax.errors import UserError
from ibc_jax.io import fs_error


class CheckpointError(UserError):
    """No checkpoint of a run directory can be restored (unreadable or non-finite)."""


def all_finite(tree) -> jax.Array:
    """Bool scalar: every floating-point value of `tree` is finite (no NaN, no inf)."""
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else (
        jnp.bool_(True))


def checkpoint_manager(workdir: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(workdir, "checkpoints")),
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
    )


def has_checkpoint(workdir: str) -> bool:
    """Whether `workdir/checkpoints` holds a (finished) checkpoint step directory."""
    path = os.path.join(workdir, "checkpoints")
    return os.path.isdir(path) and any(name.isdigit() for name in os.listdir(path))


def _reason(e: Exception) -> str:
    """One short line: tensorstore messages run to kilobytes (specs), the cause is at the end."""
    lines = [line for line in str(e).splitlines() if line.strip()]
    text = lines[0].split(" [tensorstore_spec")[0] if lines else ""
    if len(text) > 240:
        text = f"{text[:80]} ... {text[-150:]}"
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _read_all(step_dir: str) -> None:
    """Reads every value of the step's OCDBT stores one at a time (raises on a bad byte range or
    checksum). orbax reads them concurrently and, on the first failure, leaves the other reads
    printing tracebacks into a closed event loop; this check fails first, and quietly."""
    import tensorstore as ts

    for manifest in sorted(glob.glob(os.path.join(step_dir, "*", "manifest.ocdbt"))):
        store = ts.KvStore.open({"driver": "ocdbt",
                                 "base": f"file://{os.path.dirname(manifest)}/"}).result()
        for key in store.list().result():
            store.read(key).result()


def _restore(mngr: ocp.CheckpointManager, step: int, target: AgentState) -> AgentState:
    """Restores `step` onto `target` (a checkpoint of another state structure fails)."""
    return mngr.restore(step, args=ocp.args.StandardRestore(target))


def restore_good(mngr: ocp.CheckpointManager, target: AgentState
                 ) -> tuple[AgentState | None, list[int]]:
    """`(state, bad steps)`: the newest checkpoint that restores onto `target`'s structure with
    finite values, and the newer steps that did not (each named in a warning).

    `(None, [])` when there is no checkpoint; `CheckpointError` (naming the checkpoints and what
    was wrong with the newest) when there are some but none is good.
    """
    bad, reasons = [], []
    for step in sorted(mngr.all_steps(), reverse=True):
        path = os.path.join(str(mngr.directory), str(step))
        try:
            _read_all(path)
            state = _restore(mngr, step, target)
        except Exception as e:  # orbax / tensorstore raise ValueError, KeyError, JSONDecodeError...
            reason = f"cannot be restored ({_reason(e)})"
        else:
            if bool(all_finite(state)):
                return state, bad
            reason = "holds NaN or inf values"
        logging.warning("checkpoint %s %s: trying an older one", path, reason)
        bad.append(step)
        reasons.append(f"{path} {reason}")
    if bad:
        raise CheckpointError(
            f"no checkpoint under {mngr.directory} is usable: {'; '.join(reasons)}. Delete "
            f"{mngr.directory} to train from scratch, or use a new --tag")
    return None, []


def restore_latest(workdir: str, target: AgentState) -> AgentState | None:
    """The newest good checkpoint under `workdir/checkpoints` (see `restore_good`), restored
    onto `target`'s structure; None if there is none."""
    if not os.path.isdir(os.path.join(workdir, "checkpoints")):
        return None
    with checkpoint_manager(workdir) as mngr:
        return restore_good(mngr, target)[0]


def set_aside(mngr: ocp.CheckpointManager, workdir: str, steps: list[int]) -> None:
    """Moves the unusable checkpoints `steps` to `workdir/bad_checkpoints/`, out of the way of
    the steps about to be saved again."""
    if not distributed.is_primary():  # the primary moves them; the others wait and reload
        distributed.barrier("set-aside-bad-checkpoints")
        if steps:
            mngr.reload()
        return
    for step in steps:
        src = os.path.join(str(mngr.directory), str(step))
        dst = os.path.join(workdir, "bad_checkpoints", str(step))
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        if os.path.exists(dst):
            dst = f"{dst}-{os.getpid()}"
        os.replace(src, dst)
        logging.warning("moved the unusable checkpoint %s to %s", src, dst)
    distributed.barrier("set-aside-bad-checkpoints")
    if steps:
        mngr.reload()


def save(mngr: ocp.CheckpointManager, step: int, state: AgentState | None) -> None:
    """Saves `state` at `step` (None: waits for the saves in flight); a file-system error (disk
    full, read-only) is a one-line `FileSystemError` naming the checkpoint directory."""
    try:
        if state is None:
            mngr.wait_until_finished()
        else:
            mngr.save(step, args=ocp.args.StandardSave(state))
    except Exception as e:
        cause = e
        while cause is not None and not isinstance(cause, OSError):
            cause = cause.__cause__ or cause.__context__
        if cause is None:
            raise
        raise fs_error(cause, str(mngr.directory), "cannot save a checkpoint") from None
