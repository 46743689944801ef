"""Trains and evaluates IBC / MSE on the N-D particle task (mirrors the original `train_eval.py`).

    python -m experiments.particle.train_eval --task=PARTICLE \
        --config=experiments/configs/particle_ibc_langevin.py:cpu --tag=ibc --dim=2

Gin bindings become config overrides (`--config.train.num_steps=2000`). The run lives in
`--root_dir/<config name>/<tag>[/<time>]`, with `operative_config.json`, `metrics.jsonl`,
`tensorboard/`, `checkpoints/` (a rerun of the same command without `--add_time` resumes; a
rerun with another config is refused, except a larger `train.num_steps`; an unusable checkpoint
is moved to `bad_checkpoints/` and the previous one resumes) and `results.json` (final
evaluation, wall times). The oracle dataset is collected first if missing. Bad flags, config
values and files are reported as one `error:` line (exit code 2). Several processes train
together with `--coordinator_address=host:port --num_processes=N --process_id=R` (or
`--distributed` under Slurm / Open MPI), the batch split over all their devices (docs/scale.md).
"""

from __future__ import annotations

import json

from absl import flags
from ml_collections import config_flags

from experiments.particle.pipeline import run_dir, train_eval
from ibc_jax import cli, distributed
from ibc_jax.errors import UserError

FLAGS = flags.FLAGS


def define_flags() -> None:
    cli.define_config_file(
        "config", "experiments/configs/particle_ibc_langevin.py", "Experiment config file.",
        lock_config=True,
    )
    flags.DEFINE_enum("task", "PARTICLE", ["PARTICLE"], "Task.")
    flags.DEFINE_string("tag", "default", "Run tag (a directory level).")
    flags.DEFINE_bool("add_time", False, "Append the start time to the run directory.")
    flags.DEFINE_string("root_dir", "ibc_logs", "Root of all runs.")
    flags.DEFINE_bool("video", False, "Write a picture of evaluation rollouts (rollouts.png).")
    flags.DEFINE_bool("skip_eval", False, "Train only.")
    flags.DEFINE_integer("dim", None, "Task dimension (overrides config.data.dim).")
    flags.DEFINE_string("dataset_path", None, "TFDS data dir (overrides config.data.dataset_path).")
    flags.DEFINE_bool("data_parallel", False, "Shard batches over all devices (automatic if >1).")
    flags.DEFINE_bool("progress", True, "Show a tqdm progress bar.")
    distributed.define_flags()


def main(argv):
    del argv
    if distributed.initialize(distributed.spec_from_flags()) and FLAGS.add_time:
        raise UserError("--add_time names the run directory by each process' clock: with "
                        "several processes give a --tag instead")
    config = FLAGS.config
    with config.unlocked():
        if FLAGS.dim is not None:
            config.data.dim = FLAGS.dim
        if FLAGS.dataset_path is not None:
            config.data.dataset_path = FLAGS.dataset_path
    workdir = run_dir(FLAGS.root_dir, config_flags.get_config_filename(FLAGS["config"]),
                      FLAGS.tag, FLAGS.add_time)
    summary = train_eval(config, workdir, FLAGS.skip_eval, FLAGS.video, FLAGS.data_parallel,
                         FLAGS.progress)
    if distributed.is_primary():
        print(json.dumps({"workdir": workdir, **summary}, indent=2))


if __name__ == "__main__":
    define_flags()
    cli.run(main)
