"""Writes the TFDS shards of the gaze episodes for a gaze config (the corpus must exist).

    python -m experiments.gaze.write_shards --gaze_config=experiments/configs/gaze.py:run \
        [-- --direct_running_mode=multi_processing --direct_num_workers=4]

Options after `--` are Apache Beam's: the shards are then written by a Beam pipeline (TFDS's
Beam support, `data_prep.gaze.beam`; Flink / Spark / Dataflow with `--runner=...`,
docs/scale.md), the same records as in this process; `make run` then finds them present.
"""

from absl import flags

from experiments.gaze import pipeline
from ibc_jax import cli


def define_flags() -> None:
    cli.define_config_file("gaze_config", "experiments/configs/gaze.py:run",
                           "Gaze task config (corpus, shards).")


def main(argv):
    g = flags.FLAGS.gaze_config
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
