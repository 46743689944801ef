"""Trains and evaluates one agent on one facilitator type and fold (the corpus must exist).

    python -m experiments.gaze.train_eval --config=experiments/configs/gaze_ibc.py:run \
        --gaze_config=experiments/configs/gaze.py:run --type=teacher --fold=0 --design=paper

`--design`: a name of experiments/configs/gaze_designs.py (action representation, cues, agent
overrides).
"""

import json

from absl import flags

from experiments.gaze import pipeline
from ibc_jax import cli


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze_ibc.py:run", "Agent config file.")
    cli.define_config_file("gaze_config", "experiments/configs/gaze.py:run",
                           "Gaze task config (corpus, shards, evaluation).")
    flags.DEFINE_string("type", "teacher", "Facilitator type.")
    flags.DEFINE_integer("fold", 0, "Fold of the gaze config's split scheme.")
    flags.DEFINE_string("design", "paper", "Design (experiments/configs/gaze_designs.py).")


def main(_):
    f = flags.FLAGS
    pipeline.check_configs(f.config, f.gaze_config)
    builder = pipeline.write_shards(f.gaze_config)
    row = pipeline.train_eval(f.config, f.gaze_config, builder, f.type, f.fold,
                              design=f.design)
    print(json.dumps(row, indent=2, default=float))


if __name__ == "__main__":
    define_flags()
    cli.run(main)
