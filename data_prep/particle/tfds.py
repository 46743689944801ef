"""Particle oracle demonstrations as a TFDS dataset (TFRecord shards), and their reader.

Writing: `write_dataset` hands numpy episodes (`data_prep.particle.collect`) to the
`ParticleOracle` builder (`tfds.core.GeneratorBasedBuilder`, one BuilderConfig per dimension),
which writes `data_dir/particle_oracle/dim_<N>/<version>/particle_oracle-train.tfrecord-XXXXX-of-
YYYYY` plus `dataset_info.json` / `features.json`.

One example = one episode: `observation/{pos_agent, pos_first_goal, pos_second_goal, vel_agent}`
`[T, N]` float32 (the observation each action was chosen from), `action [T, N]` float32,
`episode_id` int64.

`write_dataset` also writes `shard_checksums.json` (byte size and SHA-256 of each shard, see
`data_prep.shards`).

Reading: `load_windows` verifies every shard (exists, non-empty, size and checksum as written,
parses, holds the number of episodes `dataset_info.json` records for it, no episode id twice —
a bad shard raises `ShardError` naming the file, nothing is skipped) and cuts windows of
`sequence_length` observations inside episodes (the first observation tiled at the start):
`{"observation": [N, sequence_length * 4 dim], "action": [N, dim]}`. `tf_dataset` streams the
same windows with shuffle and `batch(drop_remainder=True)`.

TensorFlow is imported here only (the data layer).
"""

from __future__ import annotations

import json
import os

import numpy as np
import tensorflow as tf
import tensorflow_datasets as tfds
from etils import epath

from data_prep import shards
from data_prep.shards import MissingShardError, ShardError
from ibc_jax.errors import UserError
from ibc_jax.io import lock, remove_litter
from ibc_jax.tasks.particle import env as particle

DIMS = (1, 2, 4, 8, 16, 32)
NAME = "particle_oracle"


class DatasetExistsError(UserError, FileExistsError):
    """`write_dataset` was pointed at an existing dataset."""


class ParticleConfig(tfds.core.BuilderConfig):
    def __init__(self, dim: int, **kwargs):
        super().__init__(name=f"dim_{dim}", description=f"{dim}-D particle oracle", **kwargs)
        self.dim = dim


class ParticleOracle(tfds.core.GeneratorBasedBuilder):
    """Oracle (green-then-blue) demonstrations of the N-D particle task."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "First release: episodes of the first-then-second-goal oracle."}
    BUILDER_CONFIGS = [ParticleConfig(d) for d in DIMS]
    # TFDS locates a builder's source through `importlib_resources`, which this environment may
    # lack; the path is only used to look for a (non-existent) checksums file next to it.
    code_path = epath.Path(__file__)

    def __init__(self, *, episodes: dict | None = None, policy: str = "oracle", **kwargs):
        """`episodes`: numpy episodes from `collect_episodes` (needed only to write)."""
        self._episodes = episodes
        self._policy = policy
        super().__init__(**kwargs)

    def _info(self) -> tfds.core.DatasetInfo:
        dim = self.builder_config.dim
        vec = lambda: tfds.features.Tensor(shape=(None, dim), dtype=np.float32)
        return tfds.core.DatasetInfo(
            builder=self,
            description=(
                "Oracle demonstrations of the N-D particle task of Implicit Behavioral Cloning "
                "(Florence et al. 2021): reach the first goal, then the second. One example per "
                "episode of 50 control steps."
            ),
            features=tfds.features.FeaturesDict({
                "observation": tfds.features.FeaturesDict({k: vec() for k in particle.OBS_KEYS}),
                "action": vec(),
                "episode_id": np.int64,
            }),
            supervised_keys=None,
            metadata=tfds.core.MetadataDict(policy=self._policy),
        )

    def _split_generators(self, dl_manager):
        del dl_manager
        if self._episodes is None:
            raise ValueError("ParticleOracle needs `episodes=` (from collect_episodes) to write")
        return {"train": self._generate_examples(self._episodes)}

    def _generate_examples(self, episodes):
        for i in range(len(episodes["action"])):
            yield i, {
                "observation": {k: episodes["observation"][k][i] for k in particle.OBS_KEYS},
                "action": episodes["action"][i],
                "episode_id": i,
            }


def dataset_lock(data_dir: str, dim: int):
    """The lock (`ibc_jax.io.lock`) of the dim's dataset, `<data_dir>/particle_oracle/dim_<N>/
    .lock`: held while it is collected and written, so a second job is refused (naming the
    lock file and the holder's PID) instead of colliding in TFDS' rename."""
    root = os.path.dirname(dataset_dir(data_dir, dim))
    return lock(os.path.join(root, ".lock"), f"the particle dataset {root}")


def write_dataset(episodes: dict, dim: int, data_dir: str, num_shards: int,
                  policy: str = "oracle") -> ParticleOracle:
    """Writes `episodes` as `num_shards` TFRecord shards under `data_dir` (TFDS layout).

    Refuses to touch an existing dataset (TFDS would silently reuse it, whatever its policy).
    Holds `dataset_lock` and, under it, removes what a killed write left (TFDS `incomplete.*`
    directories).
    """
    with dataset_lock(data_dir, dim):
        existing = os.path.join(dataset_dir(data_dir, dim), "dataset_info.json")
        if os.path.exists(existing):
            raise DatasetExistsError(f"a particle dataset already exists at "
                                     f"{os.path.dirname(existing)}; remove it or choose "
                                     "another --dataset_path")
        remove_litter(os.path.dirname(dataset_dir(data_dir, dim)), ("incomplete.*",),
                      "a killed dataset write")
        builder = ParticleOracle(config=f"dim_{dim}", data_dir=data_dir, episodes=episodes,
                                 policy=policy)
        tfds.disable_progress_bar()  # nested bars per split: the caller reports the stage
        builder.download_and_prepare(
            download_dir=os.path.join(data_dir, "downloads"),
            download_config=tfds.download.DownloadConfig(num_shards=num_shards,
                                                         try_download_gcs=False),
        )
        root = dataset_dir(data_dir, dim)
        shards.write_checksums(root, [os.path.basename(p) for p in shard_paths(data_dir, dim)])
    return builder


# -- reading ---------------------------------------------------------------------------------------

def dataset_dir(data_dir: str, dim: int) -> str:
    return os.path.join(data_dir, NAME, f"dim_{dim}", str(ParticleOracle.VERSION))


def shard_lengths(data_dir: str, dim: int, split: str = "train") -> list[int]:
    """Episodes per shard of `split`, as `dataset_info.json` records them (in shard order)."""
    root = dataset_dir(data_dir, dim)
    info_path = os.path.join(root, "dataset_info.json")
    if not os.path.isfile(info_path):
        raise MissingShardError(
            f"no particle dataset for dim {dim}: {info_path} is missing (collect it with "
            f"`python -m experiments.particle.policy_eval --dim={dim} --dataset_path={data_dir}`)"
        )
    try:
        with open(info_path, "rb") as f:
            info = json.loads(f.read().decode("utf-8"))
        splits = {s["name"]: s for s in info.get("splits", [])}
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError, KeyError, TypeError) as e:
        raise ShardError(f"{info_path}: not a TFDS dataset_info.json ({e})") from None
    if split not in splits:
        raise ShardError(f"{info_path} has no split {split!r} (splits: {sorted(splits)})")
    lengths = splits[split].get("shardLengths")
    try:
        lengths = [int(n) for n in lengths]
    except (TypeError, ValueError):
        raise ShardError(f"{info_path}: split {split!r}: shardLengths must be a list of "
                         f"integers, got {lengths!r}") from None
    if not lengths:
        raise ShardError(f"{info_path}: split {split!r} lists no shard")
    return lengths


def shard_paths(data_dir: str, dim: int, split: str = "train") -> list[str]:
    """The shard files `dataset_info.json` lists for `split`; errors name what is missing."""
    root = dataset_dir(data_dir, dim)
    n = len(shard_lengths(data_dir, dim, split))
    filepattern = f"{NAME}-{split}.tfrecord-{{:05d}}-of-{n:05d}"
    return [os.path.join(root, filepattern.format(i)) for i in range(n)]


def dataset_policy(data_dir: str, dim: int) -> str | None:
    """The demonstration policy recorded with the dataset (`metadata.json`), if any."""
    path = os.path.join(dataset_dir(data_dir, dim), "metadata.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f).get("policy")


def _features(dim: int) -> tfds.features.FeaturesDict:
    return ParticleOracle(config=f"dim_{dim}").info.features


def read_episodes(data_dir: str, dim: int, split: str = "train") -> list[dict]:
    """Every episode of every shard, in shard order, as numpy; bad shards raise naming the file.

    Each: {"observation": {k: [T, dim]}, "action": [T, dim], "episode_id": int} (TFDS shuffles
    episodes across shards at write time; `episode_id` is the collection index).
    """
    paths = shard_paths(data_dir, dim, split)
    what = f"the particle dataset (split {split!r})"
    shards.check_files(paths, what)
    features = _features(dim)
    episodes, seen = [], {}
    for path, expected in zip(paths, shard_lengths(data_dir, dim, split), strict=True):
        count = 0
        try:
            for record in tf.data.TFRecordDataset(path):
                ex = features.deserialize_example_np(record.numpy())
                episode = _check_episode(ex, dim, path)
                first = seen.get(episode["episode_id"])
                if first is not None:
                    raise ShardError(
                        f"{path}: episode_id {episode['episode_id']} was already read from "
                        f"{first} and again from {path} (a shard replaced by a copy?)")
                seen[episode["episode_id"]] = path
                episodes.append(episode)
                count += 1
        except (tf.errors.DataLossError, tf.errors.InvalidArgumentError) as e:
            raise ShardError(f"{path}: corrupt shard of {what} "
                             f"({type(e).__name__}: {e.message.splitlines()[0]})") from None
        shards.check_count(path, count, expected, what)
    return episodes


def _check_episode(ex: dict, dim: int, path: str) -> dict:
    obs = {k: np.asarray(ex["observation"][k], np.float32) for k in particle.OBS_KEYS}
    action = np.asarray(ex["action"], np.float32)
    for name, value in [*obs.items(), ("action", action)]:
        if value.ndim != 2 or value.shape[1] != dim or value.shape[0] != action.shape[0]:
            raise ShardError(
                f"{path}: episode {ex.get('episode_id')} field {name} has shape {value.shape}, "
                f"expected [{action.shape[0]}, {dim}]"
            )
    return {"observation": obs, "action": action, "episode_id": int(ex["episode_id"])}


def episode_windows(episode: dict, sequence_length: int) -> dict:
    """`[T, seq * 4 dim]` histories (first observation tiled) and `[T, dim]` actions."""
    flat = particle.flatten_obs(episode["observation"])  # [T, 4 dim]
    t = flat.shape[0]
    idx = np.arange(t)[:, None] + np.arange(-sequence_length + 1, 1)[None, :]  # [T, seq]
    hist = flat[np.clip(idx, 0, None)]  # [T, seq, 4 dim]
    return {"observation": hist.reshape(t, -1), "action": episode["action"]}


def load_windows(data_dir: str, dim: int, sequence_length: int = 2, split: str = "train",
                 max_episodes: int | None = None) -> dict:
    """All training windows as numpy: {"observation": [N, seq * 4 dim], "action": [N, dim]}."""
    if sequence_length < 1:
        raise UserError(f"sequence_length must be >= 1, got {sequence_length}")
    episodes = read_episodes(data_dir, dim, split)[:max_episodes]
    windows = [episode_windows(e, sequence_length) for e in episodes]
    return {k: np.concatenate([w[k] for w in windows]) for k in ("observation", "action")}


def tf_dataset(data_dir: str, dim: int, batch_size: int, sequence_length: int = 2,
               shuffle_buffer: int = 10_000, seed: int = 0, repeat: bool = True) -> tf.data.Dataset:
    """Streaming windows: shards interleaved, shuffled, `batch(batch_size, drop_remainder=True)`."""
    paths = shard_paths(data_dir, dim)
    shards.check_files(paths, "the particle dataset (split 'train')")
    features = _features(dim)
    obs_dim = len(particle.OBS_KEYS) * dim

    def windows(record):
        ex = features.deserialize_example(record)
        flat = tf.concat([ex["observation"][k] for k in particle.OBS_KEYS], axis=-1)
        t = tf.shape(flat)[0]
        idx = tf.range(t)[:, None] + tf.range(-sequence_length + 1, 1)[None, :]
        hist = tf.gather(flat, tf.maximum(idx, 0))
        return tf.data.Dataset.from_tensor_slices({
            "observation": tf.reshape(hist, [t, sequence_length * obs_dim]),
            "action": ex["action"],
        })

    ds = tf.data.Dataset.from_tensor_slices(paths).interleave(
        tf.data.TFRecordDataset, cycle_length=len(paths), num_parallel_calls=tf.data.AUTOTUNE
    ).flat_map(windows)
    if repeat:
        ds = ds.repeat()
    return ds.shuffle(shuffle_buffer, seed=seed).batch(batch_size, drop_remainder=True)
