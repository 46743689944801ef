"""Trains (or reuses) and evaluates one agent under one design on one facilitator label and
fold (the corpus must exist); prints its evaluation row as JSON.

    python -m experiments.gaze.train_eval --config=experiments/configs/gaze.py:run \
        --agent=ibc --label=teacher --fold=0 --design=facilitator
"""

import json

from absl import flags

from experiments.gaze import pipeline
from experiments.gaze.settings import TaskSettings
from ibc_jax import cli, configs


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze.py:run",
                           "Gaze config: the task's settings and both agents', one schedule.")
    flags.DEFINE_enum("agent", "ibc", ["ibc", "mse"], "Which agent.")
    flags.DEFINE_string("label", "teacher", "Facilitator label (type).")
    flags.DEFINE_integer("fold", 0, "Fold of the task's split scheme.")
    flags.DEFINE_string("design", "facilitator", "Design (experiments/configs/gaze_designs.py).")


def main(_):
    f = flags.FLAGS
    cli.quiet_libraries()
    settings = TaskSettings.from_config(f.config.task)
    configs.check_config(f.config[f.agent])
    builder = pipeline.write_shards(settings)
    row = pipeline.train_eval(f.config[f.agent], settings, builder, f.label, f.fold, f.design)
    print(json.dumps(pipeline.json_row(row), indent=2, default=float))


if __name__ == "__main__":
    define_flags()
    cli.run(main)
