"""Atomic writes: a failed write leaves the old file intact and no temp file behind."""

import json
import os

import pytest

from ibc_jax.io import atomic_json, atomic_write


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


def test_binary_and_nested_directories(tmp_path):
    path = str(tmp_path / "a" / "b" / "x.bin")
    atomic_write(path, lambda f: f.write(b"\x00\x01"), binary=True)
    assert open(path, "rb").read() == b"\x00\x01"
