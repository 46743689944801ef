"""TFDS shards: round trip, window layout, and errors naming the bad shard."""

import os

import numpy as np
import pytest

from data_prep.particle import collect
from data_prep.particle import tfds as P
from ibc_jax.tasks.particle import env as particle


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    data_dir = str(tmp_path_factory.mktemp("tfds"))
    episodes = collect.collect_episodes(dim=2, num_episodes=6, seed=0)
    P.write_dataset(episodes, 2, data_dir, num_shards=3)
    return data_dir, episodes


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_round_trip(dataset):
    data_dir, episodes = dataset
    paths = P.shard_paths(data_dir, 2)
    assert len(paths) == 3 and all(os.path.getsize(p) > 0 for p in paths)
    read = sorted(P.read_episodes(data_dir, 2), key=lambda e: e["episode_id"])
    assert [e["episode_id"] for e in read] == list(range(6))
    for i, ep in enumerate(read):
        np.testing.assert_array_equal(ep["action"], episodes["action"][i])
        for k in particle.OBS_KEYS:
            np.testing.assert_array_equal(ep["observation"][k], episodes["observation"][k][i])


def test_windows_tile_first_observation(dataset):
    data_dir, episodes = dataset
    w = P.load_windows(data_dir, 2, sequence_length=2)
    assert w["observation"].shape == (6 * 50, 16) and w["action"].shape == (6 * 50, 2)
    ep = sorted(P.read_episodes(data_dir, 2), key=lambda e: e["episode_id"])[0]
    flat = np.concatenate([ep["observation"][k] for k in particle.OBS_KEYS], axis=-1)
    win = P.episode_windows(ep, 2)
    np.testing.assert_array_equal(win["observation"][0], np.concatenate([flat[0], flat[0]]))
    np.testing.assert_array_equal(win["observation"][7], np.concatenate([flat[6], flat[7]]))
    np.testing.assert_array_equal(win["action"], ep["action"])
    w3 = P.episode_windows(ep, 3)["observation"]
    np.testing.assert_array_equal(w3[1], np.concatenate([flat[0], flat[0], flat[1]]))


def test_tf_dataset_batches(dataset):
    data_dir, _ = dataset
    w = P.load_windows(data_dir, 2)
    batch = next(iter(P.tf_dataset(data_dir, 2, batch_size=32, shuffle_buffer=100)))
    obs, act = batch["observation"].numpy(), batch["action"].numpy()
    assert obs.shape == (32, 16) and act.shape == (32, 2)
    # Every streamed window is one of the in-memory windows.
    known = {tuple(r) for r in np.concatenate([w["observation"], w["action"]], 1)}
    assert all(tuple(r) in known for r in np.concatenate([obs, act], 1))
    # drop_remainder over one pass: 300 windows → 9 full batches of 32.
    one_pass = list(P.tf_dataset(data_dir, 2, batch_size=32, repeat=False))
    assert len(one_pass) == 9


def test_corrupt_shard_names_file(dataset, tmp_path):
    data_dir = _copy(dataset[0], str(tmp_path / "d"))
    bad = P.shard_paths(data_dir, 2)[1]
    raw = bytearray(open(bad, "rb").read())
    raw[len(raw) // 2: len(raw) // 2 + 64] = b"\xff" * 64
    open(bad, "wb").write(bytes(raw))
    with pytest.raises(ValueError, match=os.path.basename(bad) + ".*sha256"):
        P.load_windows(data_dir, 2)
    os.remove(os.path.join(P.dataset_dir(data_dir, 2), "shard_checksums.json"))
    with pytest.raises(ValueError, match=os.path.basename(bad) + ".*corrupt"):
        P.load_windows(data_dir, 2)


def test_truncated_shard_names_file(dataset, tmp_path):
    data_dir = _copy(dataset[0], str(tmp_path / "d"))
    bad = P.shard_paths(data_dir, 2)[2]
    raw = open(bad, "rb").read()
    open(bad, "wb").write(raw[: len(raw) - 100])
    with pytest.raises(ValueError, match=os.path.basename(bad) + ".*bytes"):
        P.load_windows(data_dir, 2)
    os.remove(os.path.join(P.dataset_dir(data_dir, 2), "shard_checksums.json"))
    with pytest.raises(ValueError, match=os.path.basename(bad)):
        P.load_windows(data_dir, 2)


def test_missing_and_empty_shards(dataset, tmp_path):
    data_dir = _copy(dataset[0], str(tmp_path / "d"))
    paths = P.shard_paths(data_dir, 2)
    open(paths[0], "wb").close()
    with pytest.raises(ValueError, match=os.path.basename(paths[0]) + ".*empty"):
        P.load_windows(data_dir, 2)
    with pytest.raises(ValueError, match="empty"):
        P.tf_dataset(data_dir, 2, 8)
    os.remove(paths[0])
    with pytest.raises(FileNotFoundError, match=os.path.basename(paths[0]) + ".*missing"):
        P.load_windows(data_dir, 2)
    with pytest.raises(FileNotFoundError, match="dataset_info.json"):
        P.load_windows(data_dir, 4)


def test_existing_dataset_is_not_overwritten(dataset):
    data_dir, episodes = dataset
    assert P.dataset_policy(data_dir, 2) == "oracle"
    with pytest.raises(FileExistsError, match="already exists"):
        P.write_dataset(episodes, 2, data_dir, num_shards=3, policy="oracle_multimodal")


def test_shard_cut_at_a_record_boundary_names_file(dataset, tmp_path):
    """A shard cut to half (exactly one of its two records left) parses cleanly; the count in
    dataset_info.json and the checksum sidecar catch it, naming the file."""
    from ibc_jax.errors import UserError

    data_dir = _copy(dataset[0], str(tmp_path / "d"))
    bad = P.shard_paths(data_dir, 2)[1]
    raw = open(bad, "rb").read()
    open(bad, "wb").write(raw[: len(raw) // 2])
    assert sum(1 for _ in P.tf.data.TFRecordDataset(bad)) == 1  # no DataLossError by itself
    name = os.path.basename(bad)
    with pytest.raises(UserError, match=rf"{name}.*\b{len(raw)}\b.*\b{len(raw) // 2}\b"):
        P.load_windows(data_dir, 2)
    with pytest.raises(UserError, match=os.path.basename(bad)):
        P.tf_dataset(data_dir, 2, 8)
    # Without the checksum sidecar (a dataset written before it existed) the record count
    # recorded by TFDS still catches it.
    os.remove(os.path.join(P.dataset_dir(data_dir, 2), "shard_checksums.json"))
    with pytest.raises(UserError, match=os.path.basename(bad) + r".*1 record.*2"):
        P.load_windows(data_dir, 2)


def test_shard_replaced_by_a_copy_names_file(dataset, tmp_path):
    """Shards of equal length and size: a copy of another passes count and size checks; the
    checksum (or, without the sidecar, the duplicated episode ids) names it."""
    import shutil

    from ibc_jax.errors import UserError

    data_dir = _copy(dataset[0], str(tmp_path / "d"))
    paths = P.shard_paths(data_dir, 2)
    assert os.path.getsize(paths[0]) == os.path.getsize(paths[2])
    shutil.copyfile(paths[0], paths[2])
    with pytest.raises(UserError, match=os.path.basename(paths[2]) + ".*sha256"):
        P.load_windows(data_dir, 2)
    with pytest.raises(UserError, match=os.path.basename(paths[2]) + ".*sha256"):
        P.tf_dataset(data_dir, 2, 8)
    os.remove(os.path.join(P.dataset_dir(data_dir, 2), "shard_checksums.json"))
    with pytest.raises(UserError, match="episode_id .*" + os.path.basename(paths[0]) + ".*"
                       + os.path.basename(paths[2])):
        P.load_windows(data_dir, 2)


def test_checksum_sidecar_lists_every_shard(dataset):
    import hashlib
    import json

    data_dir, _ = dataset
    root = P.dataset_dir(data_dir, 2)
    sums = json.load(open(os.path.join(root, "shard_checksums.json")))
    assert sorted(sums) == sorted(os.path.basename(p) for p in P.shard_paths(data_dir, 2))
    for p in P.shard_paths(data_dir, 2):
        raw = open(p, "rb").read()
        assert sums[os.path.basename(p)] == {"bytes": len(raw),
                                             "sha256": hashlib.sha256(raw).hexdigest()}


def test_a_second_job_writing_the_dataset_is_refused_and_litter_is_removed(tmp_path, caplog):
    import logging
    import subprocess
    import sys

    from ibc_jax.io import LockedError

    data_dir = str(tmp_path / "tfds")
    root = os.path.dirname(P.dataset_dir(data_dir, 2))
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ibc_jax.io import lock\n"
         "with lock(sys.argv[1], 'x'):\n    print('locked', flush=True)\n    time.sleep(120)",
         os.path.join(root, ".lock")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(LockedError) as info:
            collect.collect_dataset(2, 2, 1, data_dir, seed=0)
        assert str(info.value).startswith(
            f"{os.path.join(root, '.lock')}: the particle dataset {root} is in use by another "
            f"job (PID {holder.pid})")
        assert os.listdir(root) == [".lock"]
    finally:
        holder.kill()
        holder.wait()
    left = os.path.join(root, "incomplete.XYZ123_1.0.0")  # a write killed mid-way
    os.makedirs(left)
    with caplog.at_level(logging.WARNING):
        collect.collect_dataset(2, 2, 1, data_dir, seed=0)
    assert not os.path.exists(left) and any(left in r.getMessage() for r in caplog.records)
    assert len(P.read_episodes(data_dir, 2)) == 2
