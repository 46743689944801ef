"""Gaze tables -> episodes -> TFDS shards on Apache Beam (TFDS's Beam support).

`data_prep.gaze.tfds.build(data_dir, corpus_dir, config, beam_options=[...])` makes the
builder's `_generate_examples` return `session_examples(...)`: a PTransform that spreads the
sessions (one element per gaze table) over the pipeline's workers, each cutting its tables into
episodes with the same function the in-process builder uses (`examples.session_examples`); TFDS then
shuffles, shards and writes them with Beam (the TFRecord files, `dataset_info.json` with the
shard lengths), and `build` adds the SHA-256 sidecar as for the in-process builder. Runners as
Beam's options say: the DirectRunner here (`--direct_running_mode=multi_processing
--direct_num_workers=N`), Flink / Spark / Dataflow on a cluster (the corpus and `data_dir` on
storage every worker reads: a shared file system, or `gs://` for Dataflow, which TFDS writes
through `tf.io.gfile`). Apache Beam is an optional extra (`pip install -e ".[beam]"`).
"""
from __future__ import annotations

from tensorflow_datasets.core.utils.lazy_imports_utils import apache_beam as beam

from data_prep.gaze import examples
from ibc_jax.errors import UserError


def pipeline_options(options):
    """`PipelineOptions` from a list of Beam command-line options (or `PipelineOptions`);
    UserError when Apache Beam is not installed."""
    try:
        from apache_beam.options.pipeline_options import PipelineOptions
    except ImportError:
        raise UserError(f"Beam options {list(options)} given, but Apache Beam is not installed: "
                        "pip install -e '.[beam]'") from None

    return options if isinstance(options, PipelineOptions) else PipelineOptions(list(options))


def _examples(name: str, corpus: str, settings):
    return list(examples.session_examples(corpus, name, settings))


def session_examples(corpus: str, sessions, settings):
    """PTransform [] -> (key, example) for the episodes of `sessions` (table names in
    `corpus`), one session per element, spread over the workers (`settings`:
    `examples.EpisodeSettings`)."""
    return (beam.Create(sorted(sessions)) | beam.Reshuffle()
            | beam.FlatMap(_examples, corpus=corpus, settings=settings))
