"""The main job (`make run`; `make gaze-table` with the `table` schedule).

Builds the default simulated corpus if the corpus directory is empty (never into a directory
of your own tables), writes the TFDS shards, trains IBC and MSE for every design of the config
(the paper's protocol, then the product default `facilitator`), facilitator label and fold of
its split scheme, evaluates them in closed loop on the held-out sessions beside the scripted
baselines, and writes / prints the report (summary, the paper's three tables, plots).

    python -m experiments.gaze.run --config=experiments/configs/gaze.py:run
    python -m experiments.gaze.run --config=experiments/configs/gaze.py:table \
        --config.task.designs=paper,facilitator --config.ibc.train.num_steps=300

Several processes (hosts) train each agent together with `--coordinator_address=host:port
--num_processes=N --process_id=R` on every process (or `--distributed` where JAX detects them:
Slurm, Open MPI; docs/scale.md): process 0 builds the corpus and shards first, every process
trains on its devices' share of each batch and evaluates its replica, process 0 writes the
report.
"""

from __future__ import annotations

import os
import sys
import time

from absl import flags

from data_prep.gaze.simulator import CORPUS, build_corpus
from experiments.gaze import pipeline, report
from experiments.gaze.settings import TaskSettings
from ibc_jax import cli, configs, devices, distributed, io


def run(config, progress: bool = True) -> dict:
    from data_prep.gaze.tfds import cells as dataset_cells

    t_start = time.time()
    s = TaskSettings.from_config(config.task)
    for agent in ("ibc", "mse"):
        configs.check_config(config[agent])
    io.check_writable_dirs({f"task.{k}": getattr(s, k) for k in ("runs_dir", "data_dir",
                                                                 "results_dir")})
    cli.stage(f"corpus: {s.corpus_dir}")
    own = pipeline.own_tables(s.corpus_dir)
    corpus = "recorded" if own else "simulated"
    if own:
        cli.note(f"your tables ({len(own)}; the default corpus is not written there)")
    elif distributed.primary_first(lambda: build_corpus(s.corpus_dir, s.num_frames), "corpus"):
        cli.note("built the default simulated corpus (16 sessions)")
    else:
        cli.note("present")
    cli.stage(f"shards: {s.data_dir} ({s.scheme}, stride {s.stride}, max gap {s.max_gap})")
    builder = distributed.primary_first(lambda: pipeline.write_shards(s), "shards")
    if s.extra_corpus_seeds:
        cli.stage(f"extra training corpora: seeds {list(s.extra_corpus_seeds)} "
                  f"({s.extra_corpus_dir(s.extra_corpus_seeds[0])}, …)")
        distributed.primary_first(lambda: pipeline.extra_builders(s), "extra corpora")
        cli.note(f"{len(CORPUS) * len(s.extra_corpus_seeds)} more simulated sessions to train on")
    cells = [(label, fold) for label, fold in dataset_cells(builder)
             if s.runs_label(label) and fold in s.folds]
    cli.note(f"{len(builder.info.splits)} splits; cells {cells}")
    rows = []
    cli.stage(f"train + evaluate: designs {list(s.designs)}")
    for label, fold in cells:
        rows += pipeline.baseline_rows(s, builder, label, fold, corpus)
    for design in s.designs:
        for label, fold in cells:
            for agent in ("ibc", "mse"):
                row = pipeline.train_eval(config[agent], s, builder, label, fold, design,
                                          progress=progress, corpus=corpus)
                rows.append(row)
                cli.note(f"{design} {agent.upper():3s} {label} fold {fold}: ASM "
                         f"{row['asm']:.2f} R² {row['r2_pitch']:.2f}/{row['r2_yaw']:.2f} "
                         f"SPARC {row['sparc_pitch']:.2f}/{row['sparc_yaw']:.2f} "
                         f"shifts/ep {row['shifts_per_episode']:.2f} "
                         f"({row['num_episodes']} episodes; train {row['train_s']:.0f} s"
                         f"{'' if row['trained_now'] else ', reused'}, eval "
                         f"{row['eval_s']:.0f} s)")
    if not distributed.is_primary():  # process 0 writes the report
        return {"rows": rows, "total_s": time.time() - t_start}
    cli.stage("report")
    md, plots = report.write_report(rows, s.results_dir)
    print()
    print(md)
    total = time.time() - t_start
    print(f"report: {s.results_dir}/tables.md, tables.csv, rows.jsonl, {len(plots)} plots")
    print(f"checkpoints and rollouts: {s.runs_dir}/<agent>-<hash>/<label>_fold<f>/")
    print(f"total {total:.0f} s")
    return {"rows": rows, "total_s": total}


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze.py:run",
                           "Gaze config: the task's settings and both agents', one schedule.")
    flags.DEFINE_integer("cpu_devices", 1, "On a CPU: devices training is data-parallel over "
                         "(1: one device whose operations use all cores, the committed results; "
                         "0: one per usable core, faster; the batch must divide by it). On "
                         "several accelerators training is data-parallel over them anyway.")
    distributed.define_flags()


def main(_):
    devices.use_cpu_cores_as_devices(flags.FLAGS.cpu_devices, "--cpu_devices")  # before JAX
    cli.quiet_libraries()
    if distributed.initialize(distributed.spec_from_flags()) and not distributed.is_primary():
        sys.stdout = open(os.devnull, "w")  # one copy of the progress lines: process 0's
    run(flags.FLAGS.config)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
