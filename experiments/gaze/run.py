"""The main job (`make run`, and `make gaze-table` with the `table` schedule).

Builds the default corpus if missing, writes the TFDS shards, trains IBC (Langevin) and MSE for
every facilitator type and fold of the configs' split scheme, evaluates them in closed loop on
the held-out sessions, and writes / prints the paper's three tables and trajectory plots.

    python -m experiments.gaze.run \
        --ibc_config=experiments/configs/gaze_ibc.py:run \
        --mse_config=experiments/configs/gaze_mse.py:run
"""

from __future__ import annotations

import json
import os
import time

from absl import flags, logging

from experiments.gaze import pipeline, tables
from experiments.gaze.build_corpus import build_corpus
from ibc_jax import cli
from ibc_jax.errors import UserError

FLAGS = flags.FLAGS
cli.define_config_file("ibc_config", "experiments/configs/gaze_ibc.py:run", "IBC config file.")
cli.define_config_file("mse_config", "experiments/configs/gaze_mse.py:run", "MSE config file.")
flags.DEFINE_bool("progress", True, "Show training progress bars.")


def run(ibc_config, mse_config, progress: bool = True) -> dict:
    t_start = time.time()
    g = ibc_config.gaze
    for config in (ibc_config, mse_config):
        pipeline.check_gaze_config(config)
    for key in ("corpus_dir", "data_dir", "scheme", "stride", "max_gap", "folds", "types"):
        if g[key] != mse_config.gaze[key]:
            raise UserError(f"ibc_config.gaze.{key} ({g[key]}) and mse_config.gaze.{key} "
                             f"({mse_config.gaze[key]}) must agree")
    print(f"[1/4] corpus: {g.corpus_dir}", flush=True)
    if build_corpus(g.corpus_dir, g.num_frames):
        print("      built the default simulated corpus (16 sessions)", flush=True)
    else:
        print("      present", flush=True)
    print(f"[2/4] shards: {g.data_dir} ({g.scheme}, stride {g.stride}, max gap {g.max_gap})",
          flush=True)
    builder = pipeline.write_shards(ibc_config)
    cells = sorted({tuple(s.split("_fold")[0:1]) + (int(s.split("_fold")[1].split("_")[0]),)
                    for s in builder.info.splits})
    cells = [(ft, fold) for ft, fold in cells if ft in g.types and fold in g.folds]
    print(f"      {builder.data_dir}: {len(builder.info.splits)} splits; cells {cells}",
          flush=True)
    rows = []
    print("[3/4] train + evaluate", flush=True)
    for ft, fold in cells:
        for config in (ibc_config, mse_config):
            row = pipeline.train_eval(config, builder, ft, fold, progress=progress)
            rows.append(row)
            print(f"      {config.agent.upper():3s} {ft:13s} fold {fold}: ASM {row['asm']:.2f} "
                  f"R2 pitch/yaw {row['r2_pitch']:.2f}/{row['r2_yaw']:.2f} SPARC pitch/yaw "
                  f"{row['sparc_pitch']:.2f}/{row['sparc_yaw']:.2f} "
                  f"({row['num_episodes']} eps; train {row['train_s']:.0f}s, "
                  f"eval {row['eval_s']:.0f}s)", flush=True)
    print("[4/4] tables and plots", flush=True)
    out = g.results_dir
    md, csv_text = tables.make_tables(rows)
    tables.write_text(os.path.join(out, "tables.md"), md)
    tables.write_text(os.path.join(out, "tables.csv"), csv_text)
    tables.write_text(os.path.join(out, "rows.jsonl"),
                      "".join(json.dumps(pipeline.json_row(r), default=float, allow_nan=False)
                              + "\n" for r in rows))
    import numpy as np

    plots = []
    for ft, fold in cells:
        ro = {r["agent"]: dict(np.load(os.path.join(r["workdir"], "rollouts.npz")))
              for r in rows if r["facilitator_type"] == ft and r["fold"] == fold}
        path = os.path.join(out, f"trajectories_{ft}_fold{fold}.png")
        tables.plot_trajectories(ro, path)
        plots.append(path)
    print()
    print(md)
    total = time.time() - t_start
    print(f"tables: {out}/tables.md, {out}/tables.csv")
    print(f"plots:  {', '.join(plots)}")
    print(f"checkpoints and rollouts: {os.path.dirname(os.path.dirname(rows[0]['workdir']))}/"
          f"{{ibc,mse}}/<type>_fold<f>/")
    print(f"total {total:.0f} s")
    return {"rows": rows, "total_s": total}


def main(_):
    logging.set_verbosity(logging.WARNING)
    import tensorflow_datasets as tfds

    tfds.disable_progress_bar()
    run(FLAGS.ibc_config, FLAGS.mse_config, FLAGS.progress)


if __name__ == "__main__":
    cli.run(main)
