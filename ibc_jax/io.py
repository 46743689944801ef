"""Atomic file writes: a temp file next to the target, renamed onto it, so no output is half-written."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from typing import IO, Any


def atomic_write(path: str, write_fn: Callable[[IO], Any], binary: bool = False) -> None:
    """Calls `write_fn(f)` on a temp file next to `path`, then renames it onto `path`."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") if binary else open(tmp, "w", newline="") as f:
            write_fn(f)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_json(path: str, obj, **json_kwargs) -> None:
    """`obj` as indented JSON at `path`, atomically; `json_kwargs` go to `json.dump`."""
    atomic_write(path, lambda f: json.dump(obj, f, indent=2, **json_kwargs))


def undefined_to_null(obj):
    """`(copy, names)`: `obj` (dicts, lists, tuples, numbers, numpy scalars) with every NaN /
    inf float as `None`, for strict JSON (`allow_nan=False`), and the dotted names replaced."""
    names: list[str] = []

    def walk(x, name):
        if isinstance(x, dict):
            return {k: walk(v, f"{name}.{k}" if name else str(k)) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v, f"{name}[{i}]") for i, v in enumerate(x)]
        if isinstance(x, bool) or x is None or isinstance(x, str):
            return x
        if hasattr(x, "item") and getattr(x, "ndim", 0) == 0:  # numpy / jax scalars
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            names.append(name)
            return None
        return x

    return walk(obj, ""), names


@contextlib.contextmanager
def atomic_directory(path: str):
    """Yields a fresh temp directory next to `path`; on success it replaces `path` as a whole
    (the old one renamed away, the new one renamed in, the old one deleted); on an exception
    `path` is left untouched and the temp directory removed. So a reader finds either the
    previous set of files or the new one, never a mix."""
    parent = os.path.dirname(os.path.abspath(path)) or "."
    os.makedirs(parent, exist_ok=True)
    base = os.path.basename(os.path.abspath(path))
    tmp = tempfile.mkdtemp(prefix=f".{base}.new-", dir=parent)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if os.path.exists(path):
        old = tempfile.mkdtemp(prefix=f".{base}.old-", dir=parent)
        os.rmdir(old)
        os.rename(path, old)
    os.rename(tmp, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
