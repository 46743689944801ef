"""Checks shared by the TFRecord readers (particle_tfds, gaze_tfds): nothing is skipped silently.

* `check_files(paths, what)`: every shard exists and is non-empty and, where the builder wrote a
  checksum sidecar (`shard_checksums.json` next to the shards, `write_checksums`), has the
  recorded byte size and SHA-256 (catches a shard cut at a record boundary, which TFRecord
  reads without error, and a shard replaced by a copy of another of the same size).
* `check_count(path, count, expected, what)`: the records read from a shard against the shard
  length TFDS recorded in `dataset_info.json` (works on datasets without a sidecar too).

Errors are `ShardError` (a `UserError`) naming the shard file; a missing shard is
`MissingShardError`, also a `FileNotFoundError`. No TensorFlow import here.
"""

from __future__ import annotations

import hashlib
import json
import os

from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json

CHECKSUMS = "shard_checksums.json"


class ShardError(UserError):
    """A TFRecord shard is missing, unreadable, or not the one the dataset was written with."""


class MissingShardError(ShardError, FileNotFoundError):
    """A shard listed by the dataset (or the `dataset_info.json` listing them) is not on disk."""


def digest(path: str) -> dict:
    """{"bytes": size, "sha256": hex digest} of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"bytes": os.path.getsize(path), "sha256": h.hexdigest()}


def write_checksums(root: str, filenames) -> str:
    """Writes `root/shard_checksums.json` ({filename: digest}) for `filenames` under `root`."""
    sums = {name: digest(os.path.join(root, name)) for name in sorted(filenames)}
    path = os.path.join(root, CHECKSUMS)
    atomic_json(path, sums)
    return path


def read_checksums(root: str) -> dict | None:
    """The sidecar of `root`, or None where the dataset has none (written before it existed)."""
    path = os.path.join(root, CHECKSUMS)
    if not os.path.exists(path):
        return None
    try:
        with open(path, "rb") as f:
            sums = json.loads(f.read().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ShardError(f"{path}: unreadable checksum sidecar ({e})") from None
    if not isinstance(sums, dict) or not all(
            isinstance(v, dict) and isinstance(v.get("bytes"), int)
            and isinstance(v.get("sha256"), str) for v in sums.values()):
        raise ShardError(f"{path}: expected {{shard file: {{'bytes': int, 'sha256': str}}}}")
    return sums


def check_files(paths: list[str], what: str) -> None:
    """Each shard exists, is non-empty and matches its sidecar digest (if any); `what` names the
    dataset / split in messages."""
    sidecars: dict[str, dict | None] = {}
    for path in paths:
        if not os.path.isfile(path):
            raise MissingShardError(f"{path}: shard of {what} is missing")
        size = os.path.getsize(path)
        if size == 0:
            raise ShardError(f"{path}: shard of {what} is empty")
        root, name = os.path.split(path)
        if root not in sidecars:
            sidecars[root] = read_checksums(root)
        want = (sidecars[root] or {}).get(name)
        if want is None:
            if sidecars[root] is not None:
                raise ShardError(f"{path}: shard of {what} is not listed in "
                                 f"{os.path.join(root, CHECKSUMS)}")
            continue
        if size != want["bytes"]:
            raise ShardError(f"{path}: shard of {what} was written with {want['bytes']} bytes, "
                             f"found {size} (truncated or replaced)")
        found = digest(path)["sha256"]
        if found != want["sha256"]:
            raise ShardError(f"{path}: shard of {what} has sha256 {found[:16]}…, written with "
                             f"{want['sha256'][:16]}… (replaced or modified)")


def check_count(path: str, count: int, expected: int | None, what: str) -> None:
    """Records read from `path` against the shard length in `dataset_info.json`."""
    if expected is not None and count != expected:
        raise ShardError(f"{path}: shard of {what} holds {count} record(s), dataset_info.json "
                         f"says {expected} (truncated or replaced)")
    if count == 0:
        raise ShardError(f"{path}: shard of {what} holds no record")
