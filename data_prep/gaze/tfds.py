"""TFDS builder of the gaze-facilitation episodes, and the reader the training pipeline uses.

`GazeFacilitation` reads a corpus directory of gaze tables (`<session>.csv` + `.meta.json`, see
data_prep/gaze/table.py) given as the TFDS manual dir, cuts episodes (data_prep/gaze/windows.py)
and writes them as TFRecord shards, one TFDS split per (facilitator type, fold, train|test) of the
config's split scheme (`splits.split_name`, e.g. `teacher_fold0_train`, or
`moderator_fold1_test` for a corpus labelled `moderator`; `cells` lists the (label, fold) pairs
a dataset holds). One BuilderConfig per split scheme (`paper_2fold`,
`kfold3`); a custom `ShardConfig` (other stride / gap / folds / episode rule) may be passed.
Each episode carries the frame rate of its table (`fps`), the per-frame participant mask
(`valid [50, 5]`) and, since 1.4.0, the per-frame directions of the participants' faces as the
facilitator sees them (`faces [50, 5, 2]`, from the table's face columns or seats).

`load_split` reads a split back into `ibc_jax.tasks.gaze.episodes.Episodes` (NumPy, in memory,
with the split's one frame rate), checking
each shard with `data_prep.shards` (also used by the particle reader): a missing, corrupt or
truncated shard, one whose size / SHA-256 differs from `shard_checksums.json` (written by `build`)
or whose episode count differs from `dataset_info.json`'s shard length raises `ShardError`
naming the file.
`build(..., beam_options=...)` writes the same shards through Apache Beam (TFDS's Beam support:
`_generate_examples` returns a PTransform, `data_prep.gaze.beam`), for corpora of many sessions.
This module is the only place in the gaze task that imports TensorFlow.
"""

from __future__ import annotations

import glob
import os
import re

import numpy as np
import tensorflow as tf
import tensorflow_datasets as tfds
from etils import epath

from data_prep import shards
from data_prep.gaze.examples import EpisodeSettings, session_examples
from data_prep.gaze.splits import PARTS, make_splits, scheme_folds, split_name
from data_prep.gaze.table import read_meta
from data_prep.gaze.windows import check_episode_settings
from data_prep.shards import ShardError
from ibc_jax.errors import UserError
from ibc_jax.io import lock, remove_litter
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH, MAX_PARTICIPANTS, SPEAKING_DIM, Episodes

__all__ = ["CorpusError", "EpisodeSettings", "GazeFacilitation", "ShardConfig", "ShardError",
           "build", "cells", "load_split", "make_builder", "session_examples", "shard_paths"]


class CorpusError(UserError, FileNotFoundError):
    """The corpus directory is missing or holds no gaze table."""


def _corpus_tables(corpus: str) -> list[str]:
    paths = sorted(glob.glob(os.path.join(corpus, "*.csv")))
    if not paths:
        state = "is empty" if os.path.isdir(corpus) else "does not exist"
        raise CorpusError(f"{corpus}: corpus directory {state}: no gaze tables (*.csv) (build "
                          f"one with experiments/gaze/build_corpus.py)")
    return paths


class ShardConfig(tfds.core.BuilderConfig):
    """`scheme`: 'paper_2fold' or 'kfold' (with `k`); episodes every `stride` frames; gaps of at
    most `max_gap` frames interpolated; `folds`: which folds to write (None = all);
    `require_participants`: `make_episodes`' rule (True = the paper's: every person's gaze on
    every frame; False = the lenient rule for recordings: a participant missing beyond
    `max_gap` is zeroed and flagged 0 in that frame's mask, feature `valid`)."""

    def __init__(self, *, scheme: str, k: int = 3, stride: int = 10, max_gap: int = 5,
                 folds: tuple | None = None, require_participants: bool = True, **kwargs):
        check_episode_settings(stride, max_gap)
        kwargs.setdefault("version", GazeFacilitation.VERSION)
        super().__init__(**kwargs)
        self.scheme, self.k, self.stride, self.max_gap = scheme, k, stride, max_gap
        self.folds = None if folds is None else tuple(folds)
        self.require_participants = bool(require_participants)


class GazeFacilitation(tfds.core.GeneratorBasedBuilder):
    """Facilitator-gaze episodes (50 frames, goal = gaze at frame 49) from multiparty sessions."""

    VERSION = tfds.core.Version("1.4.0")
    RELEASE_NOTES = {
        "1.0.0": "Episodes of 50 frames; participants padded to 5 with a mask.",
        "1.1.0": "Each episode records the frame rate of its gaze table (`fps`, Hz), which "
                 "its velocities were computed with.",
        "1.2.0": "Speech activity per seat (`speaking [50, 6]`, the facilitator first) and "
                 "whether the table had it (`speaking_known`).",
        "1.3.0": "The per-frame participant mask (`valid [50, 5]`: 1 = present and gaze usable "
                 "on that frame, 0 = padding or missing there, its gaze zeroed), next to the "
                 "per-episode `mask [5]`; with the paper rule it is `mask` on every frame.",
        "1.4.0": "The per-frame directions in which the facilitator looks at each participant's "
                 "face (`faces [50, 5, 2]`, rad), from the table's face columns (people who "
                 "move are followed) or its seats; metrics that need them read them here.",
    }
    # TFDS prints "Downloading and preparing dataset …" and "… downloaded and prepared" for
    # every build; nothing is downloaded here (the shards come from local tables) and the
    # caller reports the stage.
    def _log_download_bytes(self) -> None:
        pass

    def _log_download_done(self) -> None:
        pass

    MANUAL_DOWNLOAD_INSTRUCTIONS = (
        "Pass the corpus directory (gaze tables <session>.csv + <session>.meta.json) as "
        "download_config=tfds.download.DownloadConfig(manual_dir=...). `make run` builds the "
        "default simulated corpus with experiments/gaze/build_corpus.py."
    )

    # TFDS locates the builder's source file through importlib_resources, which this
    # environment lacks for editable installs; the file is simply this one.
    @tfds.core.utils.classproperty
    @classmethod
    def code_path(cls):
        return epath.Path(__file__)

    def _info(self) -> tfds.core.DatasetInfo:
        k = EPISODE_LENGTH
        f32 = lambda shape: tfds.features.Tensor(shape=shape, dtype=np.float32)
        return self.dataset_info_from_configs(
            description=(
                "Episodes of a facilitator's gaze in group sessions: facilitator (yaw, pitch) "
                "[rad], its velocity [rad/s], every participant's gaze (padded to 5, a mask per "
                "episode and per frame), "
                "the session and facilitator type, the frame rate [Hz], speech activity per "
                "seat (when known). Config: "
                + self.builder_config.name
            ),
            features=tfds.features.FeaturesDict({
                "fac": f32((k, 2)),
                "vel": f32((k, 2)),
                "participants": f32((k, MAX_PARTICIPANTS, 2)),
                "mask": f32((MAX_PARTICIPANTS,)),
                "valid": f32((k, MAX_PARTICIPANTS)),
                "session": tfds.features.Text(),
                "facilitator_type": tfds.features.Text(),
                "start": tfds.features.Scalar(dtype=np.int64),
                "fps": tfds.features.Scalar(dtype=np.float64),
                "speaking": f32((k, SPEAKING_DIM)),
                "speaking_known": tfds.features.Scalar(dtype=np.bool_),
                "faces": f32((k, MAX_PARTICIPANTS, 2)),
            }),
            supervised_keys=None,
            homepage="docs/gaze.md",
        )

    def _sessions(self, corpus: str):
        out = []
        for path in _corpus_tables(corpus):
            meta = read_meta(path)
            out.append((os.path.basename(path)[:-4], int(meta["num_people"]),
                        meta["facilitator_type"]))
        return out

    def _split_generators(self, dl_manager):
        cfg = self.builder_config
        corpus = os.fspath(dl_manager.manual_dir)
        splits = make_splits(self._sessions(corpus), cfg.scheme, k=cfg.k)
        gens = {}
        for (ft, fold), (train, test) in sorted(splits.items()):
            if cfg.folds is not None and fold not in cfg.folds:
                continue
            gens[split_name(ft, fold, "train")] = self._generate_examples(corpus, train)
            gens[split_name(ft, fold, "test")] = self._generate_examples(corpus, test)
        return gens

    def _generate_examples(self, corpus: str, sessions):
        """The episodes of `sessions` as (key, example): a generator in this process, or, when
        `build` was given Beam options (`use_beam`), a Beam PTransform that spreads the
        sessions over the pipeline's workers (`data_prep.gaze.beam`)."""
        cfg = self.builder_config
        settings = EpisodeSettings(cfg.stride, cfg.max_gap, cfg.require_participants)
        if self.use_beam:
            from data_prep.gaze import beam

            return beam.session_examples(corpus, sessions, settings)
        return (item for name in sessions for item in session_examples(corpus, name, settings))

    use_beam = False  # set by `build(..., beam_options=...)`


GazeFacilitation.BUILDER_CONFIGS = [
    ShardConfig(name="paper_2fold", scheme="paper_2fold",
                description="The paper's 2-fold scheme on the six-person sessions (4:3, 5:2)."),
    ShardConfig(name="kfold3", scheme="kfold", k=3,
                description="3-fold by session within each facilitator type."),
]


def make_builder(data_dir: str, config: ShardConfig | str = "paper_2fold"):
    return GazeFacilitation(data_dir=data_dir, config=config)


def lock_path(builder) -> str:
    """The lock file of a builder's shards: `<data_dir>/<name>/<config>/.lock`, beside the
    version directories (and TFDS' unfinished `incomplete.*` ones)."""
    return os.path.join(os.path.dirname(os.fspath(builder.data_dir)), ".lock")


def build(data_dir: str, corpus_dir: str, config: ShardConfig | str = "paper_2fold",
          beam_options=None):
    """Writes the shards (no-op if this version/config is already complete); returns builder.

    Holds the shard directory's lock (`lock_path`; a second job gets a `LockedError` naming it
    and the holder's PID) and, under it, removes what a killed build left (TFDS `incomplete.*`
    directories, temp files). `beam_options` (Beam's command-line options as a list of
    strings, or `PipelineOptions`): the sessions are cut into episodes and the shards written
    by an Apache Beam pipeline (TFDS's Beam support), e.g. `["--direct_running_mode=multi_processing",
    "--direct_num_workers=4"]` on this machine or `["--runner=DataflowRunner", ...]`; the same
    examples as without it, and the same checks (`load_split`). None: in this process."""
    builder = make_builder(data_dir, config)
    with lock(lock_path(builder), f"the shards {builder.builder_config.name}"):
        remove_litter(os.path.dirname(lock_path(builder)), ("incomplete.*",),
                      "a killed shard build")
        remove_litter(os.fspath(builder.data_dir), ("*.tmp-*",), "a killed shard build")
        fresh = not builder.is_prepared()
        if fresh:
            _corpus_tables(corpus_dir)  # TFDS would fail with an AssertionError
        download_config = tfds.download.DownloadConfig(manual_dir=corpus_dir)
        if beam_options is not None and fresh:
            from data_prep.gaze import beam

            builder.use_beam = True
            download_config = tfds.download.DownloadConfig(
                manual_dir=corpus_dir, beam_options=beam.pipeline_options(beam_options))
        tfds.disable_progress_bar()  # nested bars per split: the caller reports the stage
        builder.download_and_prepare(download_config=download_config)
        if fresh:
            shards.write_checksums(builder.data_dir, [
                f for split in builder.info.splits.values() for f in split.filenames])
    return builder


_SPLIT = re.compile(r"(?P<label>.+)_fold(?P<fold>\d+)_(?P<part>train|test)")


def cells(builder) -> list[tuple[str, int]]:
    """The `(facilitator label, fold)` pairs with a train and a test split in the dataset,
    sorted (by label, then fold): the labels are the corpus' own (`splits.split_name`)."""
    cfg = builder.builder_config
    folds = cfg.folds if cfg.folds is not None else scheme_folds(cfg.scheme, cfg.k)
    found = {(m["label"], int(m["fold"])) for m in map(_SPLIT.fullmatch, builder.info.splits)
             if m}
    return sorted((ft, fold) for ft, fold in found if fold in folds
                  and all(split_name(ft, fold, part) in builder.info.splits for part in PARTS))


def shard_paths(builder, split: str) -> list[str]:
    if split not in builder.info.splits:
        raise ShardError(f"split {split!r} not in {builder.data_dir}; splits: "
                         f"{sorted(builder.info.splits)}")
    return [os.path.join(builder.data_dir, f) for f in builder.info.splits[split].filenames]


# Features `load_split` needs, and the version that added each (older shards lack them).
_REQUIRED = {**dict.fromkeys(Episodes.ARRAYS, "1.0.0"), "fps": "1.1.0",
             "speaking": "1.2.0", "speaking_known": "1.2.0", "valid": "1.3.0", "faces": "1.4.0"}


def load_split(builder, split: str) -> Episodes:
    """All episodes of `split` as NumPy `Episodes`; a missing / corrupt shard names the file.

    Shards of an older version (e.g. read with `tfds.builder_from_directory`) raise a
    `UserError` naming their version and the first feature they lack."""
    features = builder.info.features
    missing = [k for k in _REQUIRED if k not in features]
    if missing:
        raise UserError(f"{builder.data_dir}: shards of version {builder.info.version} lack "
                        f"{missing[0]!r} (added in {_REQUIRED[missing[0]]}); rebuild them with "
                        f"this version ({GazeFacilitation.VERSION}, data_prep.gaze.tfds.build)")
    parts = {k: [] for k in _REQUIRED}
    paths = shard_paths(builder, split)
    lengths = list(builder.info.splits[split].shard_lengths)
    what = f"split {split!r}"
    shards.check_files(paths, what)
    total = 0
    for path, expected in zip(paths, lengths, strict=True):
        ds = tf.data.TFRecordDataset(path).map(features.deserialize_example).batch(4096)
        count = 0
        try:
            for batch in tfds.as_numpy(ds):
                for k in parts:
                    parts[k].append(batch[k])
                count += len(batch["start"])
        except (tf.errors.DataLossError, tf.errors.InvalidArgumentError) as e:
            raise ShardError(f"{path}: corrupt shard of {what} "
                             f"({type(e).__name__}: {e.message.splitlines()[0]})") from None
        shards.check_count(path, count, expected, what)
        total += count
    if total == 0:
        raise ShardError(f"{builder.data_dir}: split {split!r} is empty")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    for k in ("session", "facilitator_type"):
        cat[k] = np.array([s.decode() if isinstance(s, bytes) else s for s in cat[k]], object)
    rates = np.unique(cat.pop("fps"))
    if len(rates) != 1:
        raise UserError(f"{builder.data_dir}: split {split!r} mixes frame rates "
                        f"{rates.tolist()} (fps); build a corpus of one frame rate")
    known = cat.pop("speaking_known").astype(bool)
    speaking = cat.pop("speaking")
    if known.any() and not known.all():
        raise UserError(f"{builder.data_dir}: split {split!r} mixes sessions with and without "
                        f"speech activity (no 'speaking' column: "
                        f"{sorted(set(cat['session'][~known]))}); give every table of the "
                        "corpus one (e.g. from RTTM files) or none")
    valid, faces = cat.pop("valid"), cat.pop("faces")
    return Episodes(**cat, fps=float(rates[0]), valid=valid,
                    speaking=speaking if known.all() else None, faces=faces)
