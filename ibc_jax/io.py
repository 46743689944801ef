"""Files that are never half-written, directories one job at a time, file-system errors as one line.

* `atomic_write` / `atomic_json` / `atomic_jsonl`: a temp file next to the target
  (`<path>.tmp-<pid>`), renamed onto it, so no output is half-written; `atomic_directory`: the
  same for a whole directory.
* `lock(path, what)`: an inter-process lock (`fcntl.flock` on a lock file holding the holder's
  PID, non-blocking; the OS releases it when the holder exits or crashes). A second job on the
  same directory gets a `LockedError` naming the lock file and the holder's PID.
* `check_writable(path, what)`: an output directory is created and written to (a probe file)
  before any long work, so a read-only mount or a file in its place is named at once.
* `remove_litter(directory, patterns)`: what a killed job left (temp files of dead processes,
  unfinished TFDS / orbax directories), removed under the directory's lock, with a log line.
* `fs_error(e, path, action)`: an `OSError` (disk full, read-only, not a directory, ...) as a
  `FileSystemError`, a `UserError` with one line naming the path.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import glob
import json
import math
import os
import re
import shutil
from collections.abc import Callable, Iterator
from typing import IO, Any

from absl import logging

from ibc_jax.errors import UserError


class FileSystemError(UserError):
    """A file or directory that cannot be written or read: disk full, read-only, not a directory,
    no permission (the message names the path and what to do)."""


class LockedError(UserError):
    """Another live job holds the lock of a directory (the message names the lock file and PID)."""


# What to do about each errno a user can fix; others are named by their OS message only.
_HINTS = {
    errno.ENOSPC: "the disk is full: free space or choose another directory",
    errno.EDQUOT: "the disk quota is exceeded: free space or choose another directory",
    errno.EROFS: "read-only file system: choose another directory",
    errno.EACCES: "no permission: choose another directory or fix its permissions",
    errno.EPERM: "not permitted: choose another directory or fix its permissions",
    errno.ENOTDIR: "a file stands where a directory is needed: move it or choose another path",
    errno.EISDIR: "a directory stands where a file is needed: move it or choose another path",
    errno.EFBIG: "the file is too large for the file system",
    errno.ENAMETOOLONG: "the path is too long",
    errno.EIO: "input/output error: check the disk",
}
# errno values `cli.run` reports as one line (with the file the OS names) rather than a traceback.
USER_ERRNOS = frozenset(_HINTS) | {errno.ENOENT, errno.EEXIST, errno.ENOTEMPTY, errno.EBUSY}


def fs_error(e: OSError, path: str, action: str = "cannot write") -> FileSystemError:
    """`e` as one line: `<path>: <action> (<OS message>; <what to do>)`. The path is the one
    the OS names when it names one (e.g. the directory that is read-only), else `path`."""
    where = e.filename if isinstance(e.filename, str) and e.filename else path
    reason = e.strerror or type(e).__name__
    hint = _HINTS.get(e.errno)
    return FileSystemError(f"{where}: {action} ({reason}{'; ' + hint if hint else ''})")


def atomic_write(path: str, write_fn: Callable[[IO], Any], binary: bool = False) -> None:
    """Calls `write_fn(f)` on a temp file next to `path`, then renames it onto `path`. An
    `OSError` (disk full, read-only directory, ...) becomes a `FileSystemError` naming `path`;
    the old file, if any, stays as it was and the temp file is removed."""
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(tmp, "wb") if binary else open(tmp, "w", newline="") as f:
            write_fn(f)
        os.replace(tmp, path)
    except OSError as e:
        raise fs_error(e, path) from None
    finally:
        with contextlib.suppress(OSError):
            if os.path.exists(tmp):
                os.remove(tmp)


def atomic_json(path: str, obj, **json_kwargs) -> None:
    """`obj` as indented JSON at `path`, atomically; `json_kwargs` go to `json.dump`."""
    atomic_write(path, lambda f: json.dump(obj, f, indent=2, **json_kwargs))


def atomic_jsonl(path: str, rows, **json_kwargs) -> None:
    """`rows` (dicts) as JSON lines at `path`, one object a line, atomically; `json_kwargs`
    go to `json.dumps`."""
    atomic_write(path, lambda f: f.writelines(json.dumps(r, **json_kwargs) + "\n" for r in rows))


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


# -- directories -----------------------------------------------------------------------------

def check_writable(path: str, what: str) -> str:
    """Creates directory `path` if needed and writes and removes a probe file in it; returns
    `path`. `FileSystemError` naming `what` (e.g. `task.runs_dir`) and the path when it
    is a file, cannot be created or is not writable (read-only, no permission, disk full)."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise FileSystemError(f"{what} {path}: is a file, not a directory (move it or choose "
                              "another path)")
    probe = os.path.join(path, f".write-probe-{os.getpid()}")
    try:
        os.makedirs(path, exist_ok=True)
        with open(probe, "w") as f:
            f.write("probe\n")
        os.remove(probe)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.remove(probe)
        raise FileSystemError(str(fs_error(e, path, f"{what} is not writable"))) from None
    return path


def check_writable_dirs(named: dict[str, str]) -> None:
    """`check_writable(path, name)` for each `{name: path}` (e.g. a config's output dirs)."""
    for what, path in named.items():
        check_writable(path, what)


_PID_SUFFIX = re.compile(r"\.(?:tmp|old)-(\d+)$")  # atomic_write / atomic_directory


def pid_alive(pid: int) -> bool:
    """Whether process `pid` exists (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_litter(directory: str, patterns: tuple[str, ...] = ("*.tmp-*",),
                  what: str = "a killed job") -> list[str]:
    """Removes the entries of `directory` matching `patterns` (glob, files or directories) and
    logs one line naming them; returns their paths. A `*.tmp-<pid>` / `*.old-<pid>` entry of a
    live process is kept (it is that process' write in progress); other patterns (e.g. TFDS `incomplete.*`,
    orbax `*.orbax-checkpoint-tmp*`) must only be passed under the directory's `lock`."""
    if not os.path.isdir(directory):
        return []
    removed = []
    for name in sorted(os.listdir(directory)):
        if not any(fnmatch.fnmatch(name, p) for p in patterns):
            continue
        m = _PID_SUFFIX.search(name)
        if m and (int(m.group(1)) == os.getpid() or pid_alive(int(m.group(1)))):
            continue
        path = os.path.join(directory, name)
        try:
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)
        except FileNotFoundError:
            continue
        except OSError as e:
            raise fs_error(e, path, "cannot remove what a killed job left") from None
        removed.append(path)
    if removed:
        logging.warning("removed what %s left: %s", what, ", ".join(removed))
    return removed


@contextlib.contextmanager
def atomic_directory(path: str, expect: tuple[str, ...] | None = None) -> Iterator[str]:
    """Yields a temp directory next to `path` (`<path>.tmp-<pid>`, empty) to fill; on success
    it replaces `path` as a whole (the old directory is renamed away, the new one renamed in,
    the old one deleted), so `path` never mixes files of two runs. On an exception the old
    directory stays untouched and the temp one is removed.

    `expect`: glob patterns of the names the old directory may hold; another entry (which the
    swap would delete) raises `FileSystemError` naming it, before anything is written. A
    swap cut between its two renames (a kill) leaves `<path>.old-<pid>`: it is put back on
    the next call, and dead processes' temp directories are removed.
    """
    path = os.path.normpath(path)
    parent, base = os.path.split(os.path.abspath(path))
    os.makedirs(parent, exist_ok=True)
    if not os.path.exists(path):
        old = [p for p in sorted(glob.glob(os.path.join(parent, glob.escape(base) + ".old-*")))
               if (m := _PID_SUFFIX.search(p)) and not pid_alive(int(m.group(1)))]
        if old:
            os.rename(old[-1], path)
            logging.warning("put back %s, left by a job killed while replacing it", old[-1])
    remove_litter(parent, (glob.escape(base) + ".tmp-*", glob.escape(base) + ".old-*"))
    if os.path.exists(path) and not os.path.isdir(path):
        raise FileSystemError(f"{path}: is a file, not a directory (move it or choose another "
                              "path)")
    if expect is not None and os.path.isdir(path):
        other = [n for n in sorted(os.listdir(path))
                 if not any(fnmatch.fnmatch(n, p) for p in expect)]
        if other:
            raise FileSystemError(
                f"{path}: holds {other[:3]}{' ...' if len(other) > 3 else ''}, which replacing "
                "it would delete: move them or choose another directory")
    tmp = os.path.join(parent, f"{base}.tmp-{os.getpid()}")
    if os.path.exists(tmp):
        shutil.rmtree(tmp)
    try:
        os.makedirs(tmp)
    except OSError as e:
        raise fs_error(e, tmp) from None
    try:
        yield tmp
        old = os.path.join(parent, f"{base}.old-{os.getpid()}")
        had_old = os.path.exists(path)
        if had_old:
            os.rename(path, old)
        try:
            os.rename(tmp, path)
        except BaseException:
            if had_old:
                os.rename(old, path)
            raise
        if had_old:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as e:
        raise fs_error(e, path) from None
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp, ignore_errors=True)


# -- locks -----------------------------------------------------------------------------------

# Locks this process holds: real path -> [file, depth]. flock locks belong to an open file, so
# a second open of the same lock file in this process would conflict with the first: nested
# `lock` calls on one path re-enter instead.
_HELD: dict[str, list] = {}


def lock_holder(path: str) -> int | None:
    """The PID written in lock file `path` (None when absent or unreadable)."""
    try:
        with open(path) as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


@contextlib.contextmanager
def lock(path: str, what: str) -> Iterator[str]:
    """Holds the inter-process lock file `path` (created with its directory) for the block;
    `what` names what it protects (e.g. "the training run in runs/x"). Non-blocking: when
    another live process holds it, `LockedError` names the file and the holder's PID. The
    holder's PID is written in the file; the OS drops the lock when the holder exits, however
    it ends, so a killed job leaves no stale lock (the file stays, unlocked)."""
    key = os.path.realpath(path)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield path
        finally:
            _HELD[key][1] -= 1
        return
    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        f = open(path, "a+")
    except OSError as e:
        raise fs_error(e, path, f"cannot create the lock file of {what}") from None
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        f.close()
        if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise fs_error(e, path, f"cannot lock {what}") from None
        pid = lock_holder(path)
        raise LockedError(
            f"{path}: {what} is in use by another job (PID {pid if pid else 'unknown'}); wait "
            "for it to finish, or use another directory") from None
    try:
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
    except OSError as e:
        f.close()
        raise fs_error(e, path, f"cannot write the lock file of {what}") from None
    _HELD[key] = [f, 1]
    try:
        yield path
    finally:
        del _HELD[key]
        f.close()  # closing the file releases the flock
