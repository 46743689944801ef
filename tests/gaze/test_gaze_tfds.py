import os

import numpy as np
import pytest

from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.table import read_table, write_table
from data_prep.gaze.tfds import ShardConfig, ShardError, build, cells, load_split, shard_paths
from data_prep.gaze.windows import make_episodes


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
    assert builder.info.version == "1.4.0"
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
    # The per-frame mask (paper rule: the per-episode mask on every frame).
    assert eps.valid.shape == (len(eps), 50, 5)
    np.testing.assert_array_equal(eps.valid[order], expected.frame_mask)
    assert set(eps.facilitator_type) == {"musician"}
    assert eps.fps == expected.fps == 30.0
    # Speech activity per seat (facilitator first) comes back from the shards.
    assert eps.speaking.shape == (len(eps), 50, 6)
    np.testing.assert_array_equal(eps.speaking[order], expected.speaking)
    assert (eps.speaking.sum(-1) == 1).all()  # the simulator: one turn holder per frame
    # The participants' face directions, per frame, as the table's geometry gives them.
    assert eps.faces.shape == (len(eps), 50, 5, 2)
    np.testing.assert_allclose(eps.faces[order], expected.faces, atol=1e-6)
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


def _gappy_corpus(corpus):
    """Two 6-person and two 4-person sessions; in the first, participant slots 1 and 3 are
    missing on frames beyond the gap limit (110..129 and 95..117)."""
    import dataclasses

    for i, ft in enumerate(["teacher", "teacher", "musician", "musician"]):
        table, _ = simulate_session(SimConfig(num_people=6 - 2 * (i % 2), num_frames=300,
                                              facilitator_type=ft), seed=i, name=f"g{i}")
        if i == 0:
            valid, yaw, pitch = table.valid.copy(), table.yaw.copy(), table.pitch.copy()
            parts = [p for p in range(table.num_people) if p != table.facilitator_person]
            cols = [parts[1], parts[3]]
            valid[:, cols] = True  # the simulator's own dropouts filled in on these two
            yaw[:, cols] = np.nan_to_num(yaw[:, cols])
            pitch[:, cols] = np.nan_to_num(pitch[:, cols])
            valid[110:130, parts[1]] = False
            valid[95:118, parts[3]] = False
            table = dataclasses.replace(table, valid=valid, yaw=yaw, pitch=pitch)
        write_table(table, str(corpus / f"g{i}_{ft}.csv"))


def test_per_frame_mask_round_trips_through_shards(tmp_path):
    """Lenient episodes (participants missing on some frames) come back from the shards with
    their per-frame mask intact, and give the same observations as before writing."""
    from ibc_jax.tasks.gaze.observation import episode_observations

    corpus = tmp_path / "corpus"
    _gappy_corpus(corpus)
    cfg = ShardConfig(name="lenient_k2", scheme="kfold", k=2, stride=10,
                      require_participants=False)
    builder = build(str(tmp_path / "tfds"), str(corpus), cfg)
    got = {}
    for split in builder.info.splits:
        eps = load_split(builder, split)
        for i in np.flatnonzero(eps.session == "g0_teacher"):
            got[int(eps.start[i])] = eps.take(np.array([i]))
    expected, counts = make_episodes(read_table(str(corpus / "g0_teacher.csv")), stride=10,
                                     require_participants=False)
    assert counts["masked_participant_frames"] > 0
    assert sorted(got) == expected.start.tolist()
    for i, start in enumerate(expected.start):
        e = got[int(start)]
        np.testing.assert_array_equal(e.valid[0], expected.valid[i])
        np.testing.assert_allclose(episode_observations(e)[0],
                                   episode_observations(expected.take(np.array([i])))[0],
                                   atol=1e-4)
    e = got[80]  # frames 80..129: slot 1 gone from 110, slot 3 on 95..117
    np.testing.assert_array_equal(e.valid[0, :, 1], np.arange(80, 130) < 110)
    np.testing.assert_array_equal(e.valid[0, :, 3],
                                  ~np.isin(np.arange(80, 130), np.arange(95, 118)))
    np.testing.assert_array_equal(e.mask[0], [1, 1, 1, 1, 1])
    assert (e.participants[0][e.valid[0] == 0] == 0).all()


def test_version_1_3_shards_are_named_not_misread(tmp_path):
    """Shards written by version 1.3.0 (no `faces` feature), opened from their directory, are
    refused with one line naming their version and what they lack: their face directions
    would otherwise be guessed from seats."""
    import tensorflow_datasets as tfds

    from data_prep.gaze.tfds import GazeFacilitation
    from ibc_jax.errors import UserError

    class OldGaze(GazeFacilitation, skip_registration=True):
        VERSION = tfds.core.Version("1.3.0")

        def _info(self):
            feats = {k: v for k, v in super()._info().features.items() if k != "faces"}
            return self.dataset_info_from_configs(
                description="1.3.0 layout", features=tfds.features.FeaturesDict(feats))

        def _generate_examples(self, corpus, sessions):
            for key, ex in super()._generate_examples(corpus, sessions):
                ex.pop("faces")
                yield key, ex

    corpus = tmp_path / "corpus"
    _gappy_corpus(corpus)
    cfg = ShardConfig(name="old_k2", scheme="kfold", k=2, stride=40, version="1.3.0")
    old = OldGaze(data_dir=str(tmp_path / "tfds"), config=cfg)
    old.download_and_prepare(download_config=tfds.download.DownloadConfig(
        manual_dir=str(corpus)))
    reader = tfds.builder_from_directory(old.data_dir)
    assert str(reader.info.version) == "1.3.0" and "faces" not in reader.info.features
    with pytest.raises(UserError, match=r"shards of version 1\.3\.0 lack 'faces' \(added in "
                                        r"1\.4\.0\); rebuild them with this version \(1\.4\.0"):
        load_split(reader, "teacher_fold0_test")


def test_older_shards_fail_naming_the_version():
    """Shards older than 1.2.0 (no speech features) fail with one line naming the version."""
    from types import SimpleNamespace

    from ibc_jax.errors import UserError

    feats = {k: None for k in ("fac", "vel", "participants", "mask", "session",
                               "facilitator_type", "start", "fps")}
    old = SimpleNamespace(info=SimpleNamespace(features=feats, version="1.1.0"),
                          data_dir="/data/gaze_facilitation/x/1.1.0")
    with pytest.raises(UserError, match=r"/data/gaze_facilitation/x/1\.1\.0: shards of version "
                                        r"1\.1\.0 lack 'speaking' \(added in 1\.2\.0\); "
                                        r"rebuild them with this version \(1\.4\.0"):
        load_split(old, "teacher_fold0_train")


def test_pipeline_shards_follow_the_gaze_config_episode_rule(tmp_path):
    """`task.require_participants=False` reaches the pipeline's shard step: with a
    participant missing beyond the gap limit on some frames, the lenient shards hold every
    episode `make_episodes` cuts with the lenient rule, more than the paper rule's, and the two
    kinds of shards (and runs) never share a directory."""
    import copy

    from experiments.configs import gaze
    from experiments.gaze import pipeline
    from experiments.gaze.settings import TaskSettings
    from ibc_jax.tasks.gaze.design import PAPER_PROTOCOL

    corpus = tmp_path / "corpus"
    _gappy_corpus(corpus)
    c = gaze.get_config("run")
    t = c.task
    t.corpus_dir, t.data_dir = str(corpus), str(tmp_path / "tfds")
    t.scheme, t.k, t.folds, t.stride = "kfold", 2, (0, 1), 10
    lenient_task = copy.deepcopy(t)
    lenient_task.require_participants = False
    assert t.require_participants is True  # the paper's rule by default
    g, lenient = TaskSettings.from_config(t), TaskSettings.from_config(lenient_task)
    got = {}
    for rule, cfg in (("paper", g), ("lenient", lenient)):
        builder = pipeline.write_shards(cfg)
        assert builder.builder_config.require_participants is (rule == "paper")
        # Every session is in exactly one test split (kfold): their union is all episodes.
        got[rule] = {(str(s), int(t)) for split in builder.info.splits if split.endswith("test")
                     for eps in [load_split(builder, split)]
                     for s, t in zip(eps.session, eps.start, strict=True)}
        got[rule + "_dir"] = builder.data_dir
    for rule, strict in (("paper", True), ("lenient", False)):
        expected = set()
        for path in sorted(corpus.glob("*.csv")):
            eps, _ = make_episodes(read_table(str(path)), stride=10, max_gap=5,
                                   require_participants=strict)
            expected |= {(path.stem, int(t)) for t in eps.start}
        assert got[rule] == expected, rule
    assert len(got["lenient"]) > len(got["paper"]) and got["paper"] < got["lenient"]
    assert got["paper_dir"] != got["lenient_dir"] and "_lenient_" in got["lenient_dir"]
    assert "_lenient" not in got["paper_dir"] and "kfold2_s10_g5_" in got["paper_dir"]
    hashes = {pipeline.record_hash(pipeline.train_record(c.mse, s, PAPER_PROTOCOL))
              for s in (g, lenient)}
    assert len(hashes) == 2  # the two rules never share a run directory


def _tiny_corpus(corpus, frames=120):
    for i in range(2):
        table, _ = simulate_session(SimConfig(num_people=4, num_frames=frames,
                                              facilitator_type="teacher"), seed=i, name=f"s{i}")
        write_table(table, str(corpus / f"s{i}.csv"))
    return str(corpus)


def test_a_second_build_of_the_shards_is_refused_naming_the_lock(tmp_path):
    import subprocess
    import sys

    from data_prep.gaze.tfds import lock_path, make_builder
    from ibc_jax.io import LockedError

    corpus = _tiny_corpus(tmp_path / "corpus")
    cfg = ShardConfig(name="lock_k2", scheme="kfold", k=2, stride=40)
    path = lock_path(make_builder(str(tmp_path / "tfds"), cfg))
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ibc_jax.io import lock\n"
         "with lock(sys.argv[1], 'x'):\n    print('locked', flush=True)\n    time.sleep(120)",
         path], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(LockedError) as info:
            build(str(tmp_path / "tfds"), corpus, cfg)
        assert str(info.value).startswith(f"{path}: the shards lock_k2 is in use by another "
                                          f"job (PID {holder.pid})")
        assert os.listdir(os.path.dirname(path)) == [".lock"]  # TFDS did not start
    finally:
        holder.kill()
        holder.wait()
    assert cells(build(str(tmp_path / "tfds"), corpus, cfg)) == [("teacher", 0), ("teacher", 1)]


def test_a_killed_builds_incomplete_directory_is_removed(tmp_path, caplog):
    import logging

    from data_prep.gaze.tfds import lock_path, make_builder

    corpus = _tiny_corpus(tmp_path / "corpus")
    cfg = ShardConfig(name="litter_k2", scheme="kfold", k=2, stride=40)
    root = os.path.dirname(lock_path(make_builder(str(tmp_path / "tfds"), cfg)))
    left = os.path.join(root, "incomplete.AB12CD_1.4.0")
    os.makedirs(left)
    open(os.path.join(left, "gaze_facilitation-teacher_fold0_train.tfrecord-00000-of-00001"),
         "wb").write(b"\x00" * 10)
    with caplog.at_level(logging.WARNING):
        builder = build(str(tmp_path / "tfds"), corpus, cfg)
    assert not os.path.exists(left) and any(left in r.getMessage() for r in caplog.records)
    assert sorted(os.listdir(root)) == [".lock", "1.4.0"]
    assert len(load_split(builder, "teacher_fold0_test"))


@pytest.mark.parametrize("kwargs, field", [(dict(stride=0), "stride"),
                                           (dict(max_gap=-3), "max_gap")])
def test_bad_shard_settings_are_refused_before_tfds_starts(kwargs, field):
    from ibc_jax.errors import UserError

    with pytest.raises(UserError, match=rf"^{field} \("):
        ShardConfig(name="bad", scheme="kfold", k=2, **kwargs)


def test_a_shard_build_announces_no_download(tmp_path, capsys):
    """Shards come from local tables: TFDS's "Downloading and preparing dataset …" lines are
    not printed (the caller reports the stage)."""
    corpus = _tiny_corpus(tmp_path / "corpus")
    builder = build(str(tmp_path / "tfds"), corpus, ShardConfig(name="quiet_k2", scheme="kfold",
                                                                 k=2, stride=40))
    out = capsys.readouterr()
    assert builder.is_prepared()
    assert "Downloading" not in out.out + out.err and "downloaded" not in out.out + out.err
