"""Writes the TFDS shards of the gaze episodes for a gaze config (the corpus must exist).

    python -m experiments.gaze.write_shards --gaze_config=experiments/configs/gaze.py:run
"""

from absl import flags

from experiments.gaze import pipeline
from ibc_jax import cli


def define_flags() -> None:
    cli.define_config_file("gaze_config", "experiments/configs/gaze.py:run",
                           "Gaze task config (corpus, shards).")


def main(_):
    builder = pipeline.write_shards(flags.FLAGS.gaze_config)
    for name, split in sorted(builder.info.splits.items()):
        print(f"{name}: {split.num_examples} episodes, {split.num_shards} shard(s)")
    print(f"shards in {builder.data_dir}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
