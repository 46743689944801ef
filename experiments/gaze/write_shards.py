"""Writes the TFDS shards of the gaze episodes for a config (corpus must exist).

    python -m experiments.gaze.write_shards --config=experiments/configs/gaze_ibc.py:run
"""

from absl import flags

from experiments.gaze import pipeline
from ibc_jax import cli

FLAGS = flags.FLAGS
cli.define_config_file("config", "experiments/configs/gaze_ibc.py:run", "Config file.")


def main(_):
    builder = pipeline.write_shards(FLAGS.config)
    for name, split in sorted(builder.info.splits.items()):
        print(f"{name}: {split.num_examples} episodes, {split.num_shards} shard(s)")
    print(f"shards in {builder.data_dir}")


if __name__ == "__main__":
    cli.run(main)
