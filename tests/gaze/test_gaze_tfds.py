import os

import numpy as np
import pytest

from data_prep.gaze.episodes import make_episodes
from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.table import read_table, write_table
from data_prep.gaze.tfds import ShardConfig, ShardError, build, cells, load_split, shard_paths


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("gaze")
    corpus = root / "corpus"
    for i, ft in enumerate(["teacher", "teacher", "musician", "musician"]):
        table, _ = simulate_session(SimConfig(num_people=4 + 2 * (i % 2), num_frames=400,
                                              facilitator_type=ft), seed=i, name=f"s{i}")
        write_table(table, str(corpus / f"s{i}_{ft}.csv"))
    cfg = ShardConfig(name="tiny_kfold2", scheme="kfold", k=2, stride=40)
    builder = build(str(root / "tfds"), str(corpus), cfg)
    return builder, corpus


def test_round_trip(built):
    builder, corpus = built
    assert builder.info.version == "1.2.0"
    assert set(builder.info.splits) == {f"{ft}_fold{f}_{p}" for ft in ("teacher", "musician")
                                        for f in (0, 1) for p in ("train", "test")}
    assert cells(builder) == [("musician", 0), ("musician", 1), ("teacher", 0), ("teacher", 1)]
    eps = load_split(builder, "musician_fold0_test")
    (name,) = set(eps.session)
    expected, _ = make_episodes(read_table(str(corpus / f"{name}.csv")), stride=40)
    order = np.argsort(eps.start)
    np.testing.assert_array_equal(eps.start[order], expected.start)
    np.testing.assert_allclose(eps.fac[order], expected.fac, atol=1e-6)
    np.testing.assert_allclose(eps.vel[order], expected.vel, atol=1e-4)
    np.testing.assert_allclose(eps.participants[order], expected.participants, atol=1e-6)
    np.testing.assert_array_equal(eps.mask[order], expected.mask)
    assert set(eps.facilitator_type) == {"musician"}
    assert eps.fps == expected.fps == 30.0
    # Speech activity per seat (facilitator first) comes back from the shards.
    assert eps.speaking.shape == (len(eps), 50, 6)
    np.testing.assert_array_equal(eps.speaking[order], expected.speaking)
    assert (eps.speaking.sum(-1) == 1).all()  # the simulator: one turn holder per frame
    # Train and test of a fold never share a session.
    train = load_split(builder, "musician_fold0_train")
    assert not set(train.session) & set(eps.session)


def test_missing_and_corrupt_shard_named(built):
    builder, _ = built
    (path,) = shard_paths(builder, "teacher_fold1_test")
    data = open(path, "rb").read()
    os.rename(path, path + ".bak")
    try:
        with pytest.raises(ShardError, match=f"{os.path.basename(path)}.*missing"):
            load_split(builder, "teacher_fold1_test")
        with open(path, "wb") as f:
            f.write(data[:20] + b"\xff" * 64 + data[84:])
        with pytest.raises(ShardError, match=f"{os.path.basename(path)}.*sha256"):
            load_split(builder, "teacher_fold1_test")
        sidecar = os.path.join(builder.data_dir, "shard_checksums.json")
        os.rename(sidecar, sidecar + ".bak")
        try:
            with pytest.raises(ShardError, match=f"{os.path.basename(path)}.*corrupt"):
                load_split(builder, "teacher_fold1_test")
        finally:
            os.replace(sidecar + ".bak", sidecar)
    finally:
        os.replace(path + ".bak", path)


def test_cut_or_replaced_shard_named(built):
    """A shard cut after its first record (valid TFRecord framing, so TensorFlow reads it
    without error) or replaced by another split's shard: the checksum sidecar names it, and
    without the sidecar the per-shard length from dataset_info.json still does."""
    import struct

    from data_prep.shards import CHECKSUMS

    builder, _ = built
    (path,) = shard_paths(builder, "teacher_fold0_train")
    (other,) = shard_paths(builder, "teacher_fold0_test")
    n = builder.info.splits["teacher_fold0_train"].num_examples
    assert n >= 2 and builder.info.splits["teacher_fold0_test"].num_examples != n
    data = open(path, "rb").read()
    (first_len,) = struct.unpack("<Q", data[:8])
    sidecar = os.path.join(builder.data_dir, CHECKSUMS)
    os.rename(path, path + ".bak")
    try:
        for replacement, count in ((data[: 16 + first_len], 1), (open(other, "rb").read(), None)):
            with open(path, "wb") as f:
                f.write(replacement)
            with pytest.raises(ShardError, match=f"{os.path.basename(path)}.*(bytes|sha256)"):
                load_split(builder, "teacher_fold0_train")
            os.rename(sidecar, sidecar + ".bak")
            try:
                holds = f"holds {count} record" if count else "holds"
                with pytest.raises(ShardError, match=f"{os.path.basename(path)}.*{holds}.*says "
                                                     f"{n}"):
                    load_split(builder, "teacher_fold0_train")
            finally:
                os.replace(sidecar + ".bak", sidecar)
    finally:
        os.replace(path + ".bak", path)
    assert len(load_split(builder, "teacher_fold0_train").start) == n


def test_bad_table_in_corpus_is_a_user_error(tmp_path):
    """What write_shards meets: a table error reaches the caller as a GazeTableError (a
    UserError: one line, exit 2 through cli.run) naming the file and line."""
    from data_prep.gaze.table import GazeTableError
    from ibc_jax.errors import UserError

    corpus = tmp_path / "corpus"
    for i in range(2):
        table, _ = simulate_session(SimConfig(num_people=4, num_frames=120,
                                              facilitator_type="teacher"), seed=i, name=f"s{i}")
        write_table(table, str(corpus / f"s{i}.csv"))
    lines = (corpus / "s1.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[8] = "1.5"  # confidence of the 5th row
    lines[5] = ",".join(cells)
    (corpus / "s1.csv").write_text("\n".join(lines) + "\n")
    cfg = ShardConfig(name="bad_k2", scheme="kfold", k=2, stride=40)
    with pytest.raises(GazeTableError, match=r"s1\.csv: line 6, column 'confidence'"):
        build(str(tmp_path / "tfds"), str(corpus), cfg)
    with pytest.raises(UserError, match=r"empty: corpus directory does not exist"):
        build(str(tmp_path / "tfds2"), str(tmp_path / "empty"), cfg)
