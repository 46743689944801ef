"""The default corpus on disk: built once per settings, never reused for other settings, one
build per directory at a time, what a killed build left removed."""

import json
import os
import subprocess
import sys

import pytest

from data_prep.gaze.simulator import (
    CORPUS,
    LOCK,
    MANIFEST,
    build_corpus,
    corpus_manifest,
)
from ibc_jax.errors import UserError
from ibc_jax.io import LockedError


@pytest.fixture(scope="module")
def corpus_60(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("corpus") / "c60")
    assert build_corpus(out, num_frames=60)
    return out


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return str(dst)


def _frames(path):
    with open(path) as f:
        return (sum(1 for _ in f) - 1)


def test_the_manifest_records_the_settings_and_a_rerun_reuses_the_corpus(corpus_60):
    with open(os.path.join(corpus_60, MANIFEST)) as f:
        assert json.load(f) == corpus_manifest(60)
    assert corpus_manifest(60)["num_frames"] == 60
    assert not build_corpus(corpus_60, num_frames=60)  # "present"
    for name, p, _ in CORPUS:
        assert _frames(os.path.join(corpus_60, f"{name}.csv")) == 60 * p


def test_another_corpus_size_is_refused_naming_the_setting(corpus_60, tmp_path):
    out = _copy(corpus_60, tmp_path / "c")
    before = {n: os.path.getmtime(os.path.join(out, n)) for n in os.listdir(out)}
    with pytest.raises(UserError) as info:
        build_corpus(out, num_frames=120)
    message = str(info.value)
    assert message.startswith(f"{out}: the corpus there was built with other settings")
    assert "num_frames 60 (asked: 120)" in message and "seed" not in message
    assert f"use another corpus_dir, or delete {out}" in message and "\n" not in message
    after = {n: os.path.getmtime(os.path.join(out, n)) for n in os.listdir(out)
             if n != LOCK}
    assert after == {n: t for n, t in before.items() if n != LOCK}  # nothing rewritten
    with pytest.raises(UserError, match=r"seed 0 \(asked: 1\)"):
        build_corpus(out, num_frames=60, seed=1)
    assert build_corpus(out, num_frames=120, force=True)
    assert _frames(os.path.join(out, f"{CORPUS[0][0]}.csv")) == 120 * CORPUS[0][1]


def test_a_corpus_without_manifest_is_checked_by_its_tables(corpus_60, tmp_path):
    out = _copy(corpus_60, tmp_path / "old")
    os.remove(os.path.join(out, MANIFEST))  # written by code older than manifests
    with pytest.raises(UserError, match=r"\(its tables; no corpus.json\): num_frames 60 "
                                        r"\(asked: 120\)"):
        build_corpus(out, num_frames=120)
    assert not os.path.exists(os.path.join(out, MANIFEST))
    assert not build_corpus(out, num_frames=60)  # the same settings: adopted
    with open(os.path.join(out, MANIFEST)) as f:
        assert json.load(f) == corpus_manifest(60)


def test_a_changed_corpus_gets_new_shards(corpus_60, tmp_path):
    from experiments.gaze.pipeline import corpus_fingerprint

    other = str(tmp_path / "c120")
    build_corpus(other, num_frames=120)
    assert corpus_fingerprint(other) != corpus_fingerprint(corpus_60)
    assert corpus_fingerprint(_copy(corpus_60, tmp_path / "same")) == corpus_fingerprint(corpus_60)


@pytest.mark.parametrize("num_frames", [-1, 0, 49, 10**9, 1.5, True])
def test_bad_num_frames_is_a_user_error_naming_the_field(tmp_path, num_frames):
    with pytest.raises(UserError, match=r"^num_frames \(frames per simulated session\) must be "
                                        r"an integer in \[50, 1000000\]"):
        build_corpus(str(tmp_path / "c"), num_frames=num_frames)
    assert not os.path.exists(tmp_path / "c")


def test_a_second_build_of_one_directory_is_refused(tmp_path):
    out = str(tmp_path / "c")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ibc_jax.io import lock\n"
         "with lock(sys.argv[1], 'x'):\n    print('locked', flush=True)\n    time.sleep(120)",
         os.path.join(out, LOCK)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(LockedError, match=rf"in use by another job \(PID {holder.pid}\)"):
            build_corpus(out, num_frames=60)
        assert os.listdir(out) == [LOCK]
    finally:
        holder.kill()
        holder.wait()


def test_a_killed_builds_temp_files_are_removed(corpus_60, tmp_path, caplog):
    import logging

    out = _copy(corpus_60, tmp_path / "c")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    litter = os.path.join(out, f"{CORPUS[3][0]}.csv.tmp-{dead.pid}")
    open(litter, "w").write("frame,time_s\n0,")
    with caplog.at_level(logging.WARNING):
        assert not build_corpus(out, num_frames=60)
    assert not os.path.exists(litter)
    assert any(litter in r.getMessage() for r in caplog.records)


def test_a_file_in_place_of_the_corpus_directory_is_named(tmp_path):
    from ibc_jax.io import FileSystemError

    (tmp_path / "c").write_text("")
    with pytest.raises(FileSystemError, match=r"corpus_dir .*c: is a file, not a directory"):
        build_corpus(str(tmp_path / "c"), num_frames=60)
