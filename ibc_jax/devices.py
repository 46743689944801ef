"""Host CPU cores as JAX devices, for data-parallel inference on a CPU-only machine.

XLA:CPU runs one program on one device and splits each operation over the cores. For a
network of many medium-sized convolutions (L2CS's ResNet-50) that leaves the cores waiting on
each other between operations; one device per core, each running its own share of the batch,
keeps them busy (measured in docs/video.md: 147 -> 215 GFLOP/s on 2 cores). JAX fixes the
number of CPU devices when its backends start, so this must run before the first JAX
operation of the process (scripts call it first thing in `main`).
"""

from __future__ import annotations

import os
import platform
import re

import jax
from absl import logging

from ibc_jax.errors import UserError

_FLAG = re.compile(r"--xla_force_host_platform_device_count=(\d+)")


def cpu_model(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The host CPU's model name (`model name` of `cpuinfo`, e.g. "AMD EPYC"), for the
    provenance of a measured figure; the platform's processor or machine name where the file
    is missing (not Linux) or names none."""
    try:
        with open(cpuinfo, encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name") and ":" in line:
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, e.g. under `taskset` or a container
    quota's cpuset), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def use_cpu_cores_as_devices(count: int = 0, name: str = "the CPU device count") -> int:
    """Ask JAX for `count` CPU devices (0: one per usable core) -> the CPU device count the
    process ends up with. `name` is what a bad `count`'s error calls it (a script's flag).

    Leaves alone a count already set by the user (`XLA_FLAGS=
    --xla_force_host_platform_device_count=N` or `JAX_NUM_CPU_DEVICES=N`). When JAX's
    backends have already started, the count cannot change any more: the current one is kept
    and a warning says so. Accelerators are unaffected; code that shards over
    `jax.local_devices()` then uses them instead.
    """
    if count < 0:
        raise UserError(f"{name} must be >= 0 (0: one per usable core), got {count}")
    wanted = count or usable_cores()
    preset = _FLAG.search(os.environ.get("XLA_FLAGS", ""))
    if preset:
        return int(preset.group(1))
    if os.environ.get("JAX_NUM_CPU_DEVICES"):
        return int(os.environ["JAX_NUM_CPU_DEVICES"])
    try:
        jax.config.update("jax_num_cpu_devices", wanted)
    except RuntimeError:  # backends already initialised
        have = len(jax.devices("cpu"))
        if have != wanted:
            logging.warning("JAX already started with %d CPU device(s); keeping them (wanted "
                            "%d: call use_cpu_cores_as_devices before any JAX operation)",
                            have, wanted)
        return have
    return wanted
