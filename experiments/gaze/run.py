"""The main job (`make run`, and `make gaze-table` with the `table` schedules).

Builds the default corpus if missing (not in a corpus directory holding other tables, e.g. ones
from your own videos: `run.own_tables`), writes the TFDS shards, trains IBC (Langevin) and MSE for
every design of the gaze config (`designs`: the paper's protocol, then the default design), every
facilitator type and fold of its split scheme, evaluates them in closed loop on the held-out
sessions, and writes / prints the paper's three tables (each design beside the paper's figures),
the human-likeness table and trajectory plots.

    python -m experiments.gaze.run --gaze_config=experiments/configs/gaze.py:run \
        --ibc_config=experiments/configs/gaze_ibc.py:run \
        --mse_config=experiments/configs/gaze_mse.py:run

The task's settings (corpus, shards, folds, types, evaluation, directories) are the gaze
config's, shared by both agents (`--gaze_config.stride=10`); each agent config holds the agent
and its schedule (`--ibc_config.train.num_steps=300`).

Several processes (hosts) train each agent together with `--coordinator_address=host:port
--num_processes=N --process_id=R` on every process (or `--distributed` where JAX detects them:
Slurm, Open MPI; docs/scale.md): process 0 builds the corpus and shards first, every process
trains on its devices' share of each batch and evaluates its replica, process 0 writes the tables.
"""

from __future__ import annotations

import glob
import os
import sys
import time

from absl import flags, logging

from data_prep.gaze.simulator import CORPUS, build_corpus
from experiments.configs import gaze_designs
from experiments.gaze import pipeline, tables
from ibc_jax import cli, devices, distributed


def own_tables(corpus_dir: str) -> list[str]:
    """The gaze tables in `corpus_dir` that are not default-corpus sessions (e.g. tables from
    your own videos): when there is one, the default corpus is neither built nor completed
    there, so simulated sessions never mix into a corpus of recordings."""
    default = {name for name, _, _ in CORPUS}
    names = (os.path.basename(p)[:-4] for p in glob.glob(os.path.join(corpus_dir, "*.csv")))
    return sorted(n for n in names if n not in default)


def run(ibc_config, mse_config, gaze_config, progress: bool = True) -> dict:
    from data_prep.gaze.tfds import cells as dataset_cells

    t_start = time.time()
    g = gaze_config
    for config in (ibc_config, mse_config):
        pipeline.check_configs(config, g)
    print(f"[1/4] corpus: {g.corpus_dir}", flush=True)
    own = own_tables(g.corpus_dir)
    if own:
        print(f"      your tables ({len(own)}; the default corpus is not written there)",
              flush=True)
    elif distributed.primary_first(lambda: build_corpus(g.corpus_dir, g.num_frames), "corpus"):
        print("      built the default simulated corpus (16 sessions)", flush=True)
    else:
        print("      present", flush=True)
    print(f"[2/4] shards: {g.data_dir} ({g.scheme}, stride {g.stride}, max gap {g.max_gap})",
          flush=True)
    builder = distributed.primary_first(lambda: pipeline.write_shards(g), "shards")
    cells = [(ft, fold) for ft, fold in dataset_cells(builder)
             if ft in g.types and fold in g.folds]
    print(f"      {builder.data_dir}: {len(builder.info.splits)} splits; cells {cells}",
          flush=True)
    rows = []
    designs = gaze_designs.names(g.designs)
    print(f"[3/4] train + evaluate: designs {designs}", flush=True)
    for design in designs:
        for ft, fold in cells:
            for config in (ibc_config, mse_config):
                row = pipeline.train_eval(config, g, builder, ft, fold, progress=progress,
                                          design=design)
                rows.append(row)
                print(f"      {design} {config.agent.upper():3s} {ft:13s} fold {fold}: ASM "
                      f"{row['asm']:.2f} (reached {row['asm_reached']:.2f}) R2 pitch/yaw "
                      f"{row['r2_pitch']:.2f}/{row['r2_yaw']:.2f} SPARC pitch/yaw "
                      f"{row['sparc_pitch']:.2f}/{row['sparc_yaw']:.2f} (human "
                      f"{row['sparc_pitch_human']:.2f}/{row['sparc_yaw_human']:.2f}) "
                      f"({row['num_episodes']} eps; train {row['train_s']:.0f}s, "
                      f"eval {row['eval_s']:.0f}s)", flush=True)
    if not distributed.is_primary():  # process 0 writes the tables
        return {"rows": rows, "total_s": time.time() - t_start}
    print("[4/4] tables and plots", flush=True)
    out = g.results_dir
    md, plots = tables.write_report(rows, out)
    print()
    print(md)
    total = time.time() - t_start
    print(f"tables: {out}/tables.md, {out}/tables.csv")
    print(f"plots:  {', '.join(plots)}")
    print(f"checkpoints and rollouts: {g.runs_dir}/<schedule>-<hash>/<design>/{{ibc,mse}}/"
          f"<type>_fold<f>/ (e.g. {os.path.dirname(rows[0]['workdir'])})")
    print(f"total {total:.0f} s")
    return {"rows": rows, "total_s": total}


def define_flags() -> None:
    cli.define_config_file("gaze_config", "experiments/configs/gaze.py:run",
                           "Gaze task config (corpus, shards, evaluation).")
    cli.define_config_file("ibc_config", "experiments/configs/gaze_ibc.py:run", "IBC config file.")
    cli.define_config_file("mse_config", "experiments/configs/gaze_mse.py:run", "MSE config file.")
    flags.DEFINE_bool("progress", True, "Show training progress bars.")
    flags.DEFINE_integer("cpu_devices", 1, "On a CPU: devices training is data-parallel over "
                         "(1: one device whose operations use all cores, the committed results; "
                         "0: one per usable core, faster; the batch must divide by it). On "
                         "several accelerators training is data-parallel over them anyway.")
    distributed.define_flags()


def main(_):
    logging.set_verbosity(logging.WARNING)
    devices.use_cpu_cores_as_devices(flags.FLAGS.cpu_devices, "--cpu_devices")  # before JAX
    if distributed.initialize(distributed.spec_from_flags()) and not distributed.is_primary():
        sys.stdout = open(os.devnull, "w")  # one copy of the progress lines: process 0's
    import tensorflow_datasets as tfds

    tfds.disable_progress_bar()
    f = flags.FLAGS
    run(f.ibc_config, f.mse_config, f.gaze_config, f.progress)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
