"""Writes the TFDS shards of the gaze episodes for a gaze config (the corpus must exist).

    python -m experiments.gaze.write_shards --config=experiments/configs/gaze.py:run
"""

from absl import flags

from experiments.gaze import pipeline
from experiments.gaze.settings import TaskSettings
from ibc_jax import cli


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze.py:run",
                           "Gaze config (its task section: corpus, shards).")


def main(_):
    cli.quiet_libraries()
    builder = pipeline.write_shards(TaskSettings.from_config(flags.FLAGS.config.task))
    for name, split in sorted(builder.info.splits.items()):
        print(f"{name}: {split.num_examples} episodes, {split.num_shards} shard(s)")
    print(f"shards in {builder.data_dir}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
