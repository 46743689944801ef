"""Trains and evaluates one agent on one facilitator type and fold (shards must exist).

    python -m experiments.gaze.train_eval --config=experiments/configs/gaze_ibc.py:run \
        --type=teacher --fold=0
"""

import json

from absl import flags

from experiments.gaze import pipeline
from ibc_jax import cli

FLAGS = flags.FLAGS
cli.define_config_file("config", "experiments/configs/gaze_ibc.py:run", "Config file.")
flags.DEFINE_string("type", "teacher", "Facilitator type.")
flags.DEFINE_integer("fold", 0, "Fold of the config's split scheme.")


def main(_):
    builder = pipeline.write_shards(FLAGS.config)
    row = pipeline.train_eval(FLAGS.config, builder, FLAGS.type, FLAGS.fold)
    print(json.dumps(row, indent=2, default=float))


if __name__ == "__main__":
    cli.run(main)
