"""Writes the TFDS shards of the gaze episodes for a gaze config (the corpus must exist).

    python -m experiments.gaze.write_shards --config=experiments/configs/gaze.py:run \
        [-- --direct_running_mode=multi_processing --direct_num_workers=4]

Options after `--` are Apache Beam's: the shards are then written by a Beam pipeline (TFDS's
Beam support, `data_prep.gaze.beam`; Flink / Spark / Dataflow with `--runner=...`,
docs/scale.md), the same records as in this process; `make run` then finds them present.
"""

from absl import flags

from experiments.gaze import pipeline
from experiments.gaze.settings import TaskSettings
from ibc_jax import cli


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze.py:run",
                           "Gaze config (its task section: corpus, shards).")


def main(argv):
    cli.quiet_libraries()
    g = TaskSettings.from_config(flags.FLAGS.config.task)
    if len(argv) > 1:  # Beam's pipeline options
        from data_prep.gaze.tfds import build

        build(g.data_dir, g.corpus_dir, pipeline.shard_config(g), beam_options=argv[1:])
    builder = pipeline.write_shards(g)
    for name, split in sorted(builder.info.splits.items()):
        print(f"{name}: {split.num_examples} episodes, {split.num_shards} shard(s)")
    print(f"shards in {builder.data_dir}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
