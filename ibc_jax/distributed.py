"""Several processes (hosts) training one model: `jax.distributed` behind flags, and the few
rules that keep such a run equal to a one-process run.

Every process runs the same script. `initialize(spec)` (before any JAX operation) joins them:
with a coordinator address (`host:port` of process 0), the number of processes and this
process' id, or with nothing but `auto=True` where JAX detects them itself (Slurm, Open MPI,
TPU pods). After it, `jax.devices()` lists every process' devices and
`ibc_jax.training.data_mesh()` spans them all: the batch is split over all devices of all
processes, the parameters replicated, the gradient summed across processes (XLA collectives;
on CPUs over gloo, which `initialize` selects unless told otherwise).

Rules the training loop follows (`ibc_jax.training.train`): arrays that span processes are
made with `global_replicated` (each process passes its identical copy); what is written once
(logs, metrics, run records, tables) is written by the primary process (`is_primary`), after
which the others may wait at a `barrier`; checkpoints are written by orbax from every process
(it writes each replicated value once, from the primary host); values handed back to a caller
are this process' replica (`local_replica`), so evaluation code needs no change.

One process without any flag: nothing happens, `process_count() == 1`.
"""

from __future__ import annotations

import dataclasses
import re

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ibc_jax.errors import UserError


@dataclasses.dataclass(frozen=True)
class ClusterSpec:
    """How this process joins the others: `coordinator_address` (`host:port` of process 0),
    `num_processes`, `process_id` (0..num_processes-1), `local_device_ids` (the local devices
    this process uses; None: all, or JAX's choice under Slurm / Open MPI on GPUs), and `auto`:
    join even when none is given, with what JAX detects (Slurm, Open MPI, TPU)."""

    coordinator_address: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    local_device_ids: tuple[int, ...] | None = None
    auto: bool = False

    @property
    def wanted(self) -> bool:
        return self.auto or any(v is not None for v in (
            self.coordinator_address, self.num_processes, self.process_id))

    def validate(self) -> None:
        """UserError naming the flag of a value that cannot be right."""
        if self.coordinator_address is not None and not re.fullmatch(
                r"\[?[\w.:-]+\]?:\d{1,5}", self.coordinator_address):
            raise UserError(f"--coordinator_address must be host:port (process 0's address and "
                            f"a free port), got {self.coordinator_address!r}")
        if self.num_processes is not None and self.num_processes < 1:
            raise UserError(f"--num_processes must be >= 1, got {self.num_processes}")
        if self.process_id is not None:
            if self.process_id < 0:
                raise UserError(f"--process_id must be >= 0, got {self.process_id}")
            if self.num_processes is not None and self.process_id >= self.num_processes:
                raise UserError(f"--process_id ({self.process_id}) must be below --num_processes "
                                f"({self.num_processes})")


def initialize(spec: ClusterSpec) -> bool:
    """Joins the processes of `spec` (`jax.distributed.initialize`; must come before any JAX
    operation) -> whether this process is part of a distributed run. Nothing to do (no value,
    no `auto`) -> False. UserError when the values are bad or the processes cannot meet."""
    spec.validate()
    if not spec.wanted:
        return False
    if jax.config.jax_cpu_collectives_implementation is None:
        # CPU devices of several processes talk over gloo; accelerators use their own (NCCL).
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kwargs = {k: v for k, v in dataclasses.asdict(spec).items() if k != "auto" and v is not None}
    if spec.local_device_ids is not None:
        kwargs["local_device_ids"] = list(spec.local_device_ids)
    try:
        jax.distributed.initialize(**kwargs)
    except (RuntimeError, ValueError) as e:
        lines = [line for line in str(e).splitlines() if line.strip()]
        reason = lines[0] if lines else type(e).__name__
        given = ", ".join(f"--{k}={v}" for k, v in kwargs.items()) or "--distributed (auto)"
        raise UserError(f"jax.distributed.initialize({given}) failed: {reason[:300]}") from None
    return True


def process_index() -> int:
    return jax.process_index()


def process_count() -> int:
    return jax.process_count()


def is_primary() -> bool:
    """Whether this is process 0: the one that writes what is written once."""
    return jax.process_index() == 0


def spans_processes(mesh: Mesh | None) -> bool:
    """Whether `mesh` holds devices of other processes."""
    return mesh is not None and any(d.process_index != jax.process_index()
                                    for d in mesh.devices.flat)


def barrier(name: str) -> None:
    """Every process waits here until all have arrived (no-op with one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def primary_first(fn, name: str):
    """`fn()` on the primary process, then (after a barrier) on the others, which then find
    its files written (e.g. a corpus or shards: build them once, read them everywhere)."""
    if is_primary():
        out = fn()
        barrier(name)
        return out
    barrier(name)
    return fn()


def global_replicated(tree, mesh: Mesh):
    """Every array of `tree` (NumPy or process-local JAX, PRNG keys too; the same value in every
    process) as one global array replicated over all devices of `mesh`, new buffers
    (`jax.make_array_from_process_local_data`)."""
    sharding = NamedSharding(mesh, PartitionSpec())

    def one(x):
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(one(jax.random.key_data(x)),
                                            impl=jax.random.key_impl(x))
        return jax.make_array_from_process_local_data(sharding, np.asarray(x))

    return jax.tree_util.tree_map(one, tree)


def local_replica(tree):
    """Every replicated global array of `tree` as this process' copy on its first local
    device (arrays that are already process-local are returned as they are)."""

    def local(x):
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return x
        if not x.is_fully_replicated:
            raise ValueError(f"local_replica: array of shape {x.shape} is not replicated")
        return x.addressable_shards[0].data

    return jax.tree_util.tree_map(local, tree)


def define_flags() -> None:
    """The flags of a distributed run (a script's own `define_flags` calls this)."""
    from absl import flags

    flags.DEFINE_bool("distributed", False, "Join a multi-process run with what JAX detects "
                      "(Slurm, Open MPI, TPU). Implied by any of the three flags below.")
    flags.DEFINE_string("coordinator_address", None, "host:port of process 0 for "
                        "jax.distributed (every process passes the same).")
    flags.DEFINE_integer("num_processes", None, "Processes of the distributed run.")
    flags.DEFINE_integer("process_id", None, "This process' rank, 0..num_processes-1 (0 "
                         "writes logs, metrics and tables).")
    flags.DEFINE_list("local_device_ids", None, "Local devices this process uses (default: "
                      "all; under Slurm / Open MPI on GPUs JAX gives each process one).")


def spec_from_flags() -> ClusterSpec:
    from absl import flags

    f = flags.FLAGS
    try:
        ids = None if f.local_device_ids is None else tuple(int(i) for i in f.local_device_ids)
    except ValueError:
        raise UserError(f"--local_device_ids must be integers, got {f.local_device_ids}") from None
    return ClusterSpec(coordinator_address=f.coordinator_address, num_processes=f.num_processes,
                       process_id=f.process_id, local_device_ids=ids, auto=f.distributed)
