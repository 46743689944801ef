"""Gaze tables -> TFDS shards through Apache Beam (`data_prep.gaze.beam`): the in-process
builder's records, and the shard checks still hold. Skipped without Apache Beam (`make
test-scale` installs it)."""
import glob
import json
import os

import numpy as np
import pytest

pytest.importorskip("apache_beam", reason="Apache Beam is an optional extra: "
                    "pip install -e '.[beam]' (make test-scale)")

import tensorflow as tf  # noqa: E402

from data_prep import shards  # noqa: E402
from data_prep.gaze.simulator import SimConfig, simulate_session  # noqa: E402
from data_prep.gaze.table import write_table  # noqa: E402
from data_prep.gaze.tfds import ShardConfig, ShardError, build, load_split, shard_paths  # noqa: E402

TWO_WORKERS = ["--direct_running_mode=multi_processing", "--direct_num_workers=2"]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("gaze_beam")
    for i, ft in enumerate(["teacher", "teacher", "musician", "musician", "teacher"]):
        table, _ = simulate_session(SimConfig(num_people=4 + 2 * (i % 2), num_frames=400,
                                              facilitator_type=ft), seed=i, name=f"s{i}")
        write_table(table, str(root / "corpus" / f"s{i}_{ft}.csv"))
    return root


def _records(builder) -> dict:
    """{split: sorted examples} read straight from the TFRecord files, each a `tf.train.Example`
    serialized again with its feature map in key order (the byte order of a map is not fixed:
    Beam's workers write the features in another order)."""
    out = {}
    for split in builder.info.splits:
        recs = []
        for path in shard_paths(builder, split):
            recs += [tf.train.Example.FromString(r.numpy()).SerializeToString(deterministic=True)
                     for r in tf.data.TFRecordDataset(path)]
        out[split] = sorted(recs)
    return out


@pytest.mark.slow
def test_two_beam_workers_write_the_in_process_records(corpus):
    """DirectRunner, two worker processes: the same splits with the same records (order
    aside) as the in-process builder, shard lengths in dataset_info.json that match what the
    files hold, a SHA-256 sidecar that checks, and `load_split` reads the same episodes."""
    cfg = lambda: ShardConfig(name="tiny_kfold2", scheme="kfold", k=2, stride=40)
    local = build(str(corpus / "local"), str(corpus / "corpus"), cfg())
    beamed = build(str(corpus / "beam"), str(corpus / "corpus"), cfg(), beam_options=TWO_WORKERS)
    assert set(beamed.info.splits) == set(local.info.splits)
    a, b = _records(local), _records(beamed)
    assert a == b and sum(map(len, b.values())) > 20
    for split, info in beamed.info.splits.items():
        assert info.num_examples == local.info.splits[split].num_examples == len(b[split])
        paths = shard_paths(beamed, split)
        counts = [sum(1 for _ in tf.data.TFRecordDataset(p)) for p in paths]
        assert counts == list(info.shard_lengths)
        shards.check_files(paths, split)  # sizes and digests of the sidecar
        x, y = load_split(local, split), load_split(beamed, split)
        ox, oy = np.lexsort((x.start, x.session)), np.lexsort((y.start, y.session))
        np.testing.assert_array_equal(x.fac[ox], y.fac[oy])
        np.testing.assert_array_equal(x.session[ox], y.session[oy])
    sidecar = json.load(open(os.path.join(beamed.data_dir, shards.CHECKSUMS)))
    assert sorted(sidecar) == sorted(f for s in beamed.info.splits.values() for f in s.filenames)
    # The checks catch a Beam-written shard cut short.
    path = shard_paths(beamed, "teacher_fold0_train")[0]
    data = open(path, "rb").read()
    try:
        open(path, "wb").write(data[: len(data) // 2])
        with pytest.raises(ShardError, match="truncated or replaced"):
            load_split(beamed, "teacher_fold0_train")
    finally:
        open(path, "wb").write(data)


def test_in_process_runner_writes_the_same_records(corpus, tmp_path):
    """Beam's in-memory DirectRunner (no worker processes: fast) through the same PTransform."""
    cfg = lambda: ShardConfig(name="tiny_s80", scheme="kfold", k=2, stride=80, folds=(0,))
    local = build(str(tmp_path / "local"), str(corpus / "corpus"), cfg())
    beamed = build(str(tmp_path / "beam"), str(corpus / "corpus"), cfg(), beam_options=[])
    assert _records(local) == _records(beamed)
    for split in beamed.info.splits:
        shards.check_files(shard_paths(beamed, split), split)
        load_split(beamed, split)
    # A second build finds the shards complete and writes nothing.
    stamps = {p: os.stat(p).st_mtime_ns for p in glob.glob(f"{beamed.data_dir}/*")}
    build(str(tmp_path / "beam"), str(corpus / "corpus"), cfg(), beam_options=[])
    assert stamps == {p: os.stat(p).st_mtime_ns for p in stamps}
