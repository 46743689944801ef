"""Atomic writes: a failed write leaves the old file intact and no temp file behind."""

import errno
import json
import os
import subprocess
import sys

import pytest

from ibc_jax.io import (
    FileSystemError,
    LockedError,
    atomic_directory,
    atomic_json,
    atomic_jsonl,
    atomic_write,
    check_writable,
    lock,
    lock_holder,
    remove_litter,
)


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path):
    path = str(tmp_path / "out.json")
    atomic_json(path, {"a": 1})

    def broken(f):
        f.write("{half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, broken)
    assert json.load(open(path)) == {"a": 1}
    assert os.listdir(tmp_path) == ["out.json"]


def test_jsonl_rows_one_a_line_and_a_bad_row_keeps_the_old_file(tmp_path):
    path = str(tmp_path / "rows.jsonl")
    atomic_jsonl(path, [{"a": 1}, {"b": [2, 3]}])
    assert [json.loads(line) for line in open(path)] == [{"a": 1}, {"b": [2, 3]}]
    with pytest.raises(ValueError):
        atomic_jsonl(path, [{"a": 2}, {"c": float("nan")}], allow_nan=False)
    assert open(path).read() == '{"a": 1}\n{"b": [2, 3]}\n'
    assert os.listdir(tmp_path) == ["rows.jsonl"]


def test_binary_and_nested_directories(tmp_path):
    path = str(tmp_path / "a" / "b" / "x.bin")
    atomic_write(path, lambda f: f.write(b"\x00\x01"), binary=True)
    assert open(path, "rb").read() == b"\x00\x01"


# -- file-system errors ----------------------------------------------------------------------

def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_is_one_line_naming_the_file_and_the_old_file_survives(tmp_path, monkeypatch):
    path = str(tmp_path / "out.json")
    atomic_json(path, {"a": 1})

    def fills_the_disk(f):
        f.write("{half")
        _enospc()

    with pytest.raises(FileSystemError) as info:
        atomic_write(path, fills_the_disk)
    assert str(info.value).startswith(f"{path}: cannot write (No space left on device; the disk "
                                      "is full")
    assert "\n" not in str(info.value)
    assert json.load(open(path)) == {"a": 1}
    assert os.listdir(tmp_path) == ["out.json"]


def test_a_read_only_directory_is_named(tmp_path, monkeypatch):
    # Tests may run as root, where chmod does not stop writes: the OS's answer is patched in.
    real_open = open

    def read_only(file, mode="r", *args, **kwargs):
        if "w" in mode or "a" in mode:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(file))
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr("builtins.open", read_only)
    with pytest.raises(FileSystemError, match="read-only file system: choose another directory"):
        atomic_json(str(tmp_path / "x.json"), {})
    with pytest.raises(FileSystemError) as info:
        check_writable(str(tmp_path / "runs"), "task.runs_dir")
    assert "task.runs_dir is not writable" in str(info.value)
    assert str(tmp_path / "runs") in str(info.value)


def test_check_writable_makes_the_directory_and_leaves_nothing(tmp_path):
    path = str(tmp_path / "a" / "b")
    assert check_writable(path, "results_dir") == path
    assert os.path.isdir(path) and os.listdir(path) == []


def test_check_writable_refuses_a_file_in_place_of_the_directory(tmp_path):
    (tmp_path / "runs").write_text("not a directory")
    with pytest.raises(FileSystemError, match=r"runs_dir .*runs: is a file, not a directory"):
        check_writable(str(tmp_path / "runs"), "runs_dir")
    with pytest.raises(FileSystemError, match="a file stands where a directory is needed"):
        check_writable(str(tmp_path / "runs" / "sub"), "runs_dir")


# -- atomic directories ----------------------------------------------------------------------

def test_atomic_directory_replaces_the_whole_directory(tmp_path):
    out = str(tmp_path / "results")
    os.makedirs(out)
    for name in ("tables.md", "plot_old.png"):
        (tmp_path / "results" / name).write_text("old")
    with atomic_directory(out) as tmp:
        assert os.path.dirname(tmp) == str(tmp_path) and os.listdir(tmp) == []
        (tmp_path / os.path.basename(tmp) / "tables.md").write_text("new")
        assert (tmp_path / "results" / "tables.md").read_text() == "old"  # not yet swapped
    assert sorted(os.listdir(out)) == ["tables.md"]  # no plot of the previous run beside it
    assert (tmp_path / "results" / "tables.md").read_text() == "new"
    assert os.listdir(tmp_path) == ["results"]


def test_atomic_directory_keeps_the_old_one_on_failure(tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "tables.md").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(str(out)) as tmp:
            (tmp_path / os.path.basename(tmp) / "tables.md").write_text("half")
            raise KeyboardInterrupt  # a kill during the report
    assert os.listdir(out) == ["tables.md"] and (out / "tables.md").read_text() == "old"
    assert os.listdir(tmp_path) == ["results"]


def test_atomic_directory_refuses_to_delete_unexpected_files(tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "tables.md").write_text("old")
    (out / "notes.txt").write_text("mine")
    with pytest.raises(FileSystemError, match=r"holds \['notes.txt'\]"):
        with atomic_directory(str(out), expect=("tables.*",)):
            raise AssertionError("not reached")
    assert sorted(os.listdir(out)) == ["notes.txt", "tables.md"]


def test_atomic_directory_puts_back_a_directory_a_kill_left_renamed(tmp_path):
    dead = _dead_pid()
    (tmp_path / f"results.old-{dead}").mkdir()
    (tmp_path / f"results.old-{dead}" / "tables.md").write_text("old")
    (tmp_path / f"results.tmp-{dead}").mkdir()
    with atomic_directory(str(tmp_path / "results"), expect=("tables.md",)) as tmp:
        (tmp_path / os.path.basename(tmp) / "tables.md").write_text("new")
    assert os.listdir(tmp_path) == ["results"]
    assert (tmp_path / "results" / "tables.md").read_text() == "new"


# -- litter ----------------------------------------------------------------------------------

def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_remove_litter_removes_dead_jobs_temp_files_only(tmp_path, caplog):
    dead = _dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        for name in (f"a.csv.tmp-{dead}", f"b.csv.tmp-{live.pid}", f"c.tmp-{os.getpid()}",
                     "a.csv", "incomplete.abc"):
            (tmp_path / name).write_text("x")
        (tmp_path / "1.orbax-checkpoint-tmp-17").mkdir()
        removed = remove_litter(str(tmp_path), ("*.tmp-*", "*.orbax-checkpoint-tmp*"))
    finally:
        live.kill()
        live.wait()
    assert sorted(os.path.basename(p) for p in removed) == [
        "1.orbax-checkpoint-tmp-17", f"a.csv.tmp-{dead}"]
    assert sorted(os.listdir(tmp_path)) == sorted(
        ["a.csv", f"b.csv.tmp-{live.pid}", f"c.tmp-{os.getpid()}", "incomplete.abc"])
    assert remove_litter(str(tmp_path / "missing")) == []


# -- locks -----------------------------------------------------------------------------------

HOLDER = """
import sys, time
from ibc_jax.io import lock
with lock(sys.argv[1], "the test directory"):
    print("locked", flush=True)
    time.sleep(120)
"""


def _hold(path):
    """A second process holding the lock `path` (started, and holding it, on return)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, path], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_process_is_refused_naming_the_lock_and_the_holder(tmp_path):
    path = str(tmp_path / "dir" / ".lock")
    proc = _hold(path)
    try:
        with pytest.raises(LockedError) as info:
            with lock(path, "the test directory"):
                raise AssertionError("not reached")
        message = str(info.value)
        assert message.startswith(f"{path}: the test directory is in use by another job "
                                  f"(PID {proc.pid})")
        assert lock_holder(path) == proc.pid
    finally:
        proc.kill()
        proc.wait()
    # The OS released the killed holder's lock: no stale lock.
    with lock(path, "the test directory"):
        assert lock_holder(path) == os.getpid()


def test_lock_re_enters_in_one_process_and_releases_on_exit(tmp_path):
    path = str(tmp_path / ".lock")
    with lock(path, "x"):
        with lock(path, "x"):
            pass
        assert subprocess.run([sys.executable, "-c", HOLDER, path], capture_output=True,
                              timeout=60).returncode == 1  # LockedError traceback
    proc = _hold(path)  # released: another process gets it
    proc.kill()
    proc.wait()
