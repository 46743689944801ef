"""Success vs task dimension for IBC and MSE (the original's N-D particle figure), CPU-sized.

    python -m experiments.particle.sweep --dims=1,2,4,8,16,32 --num_steps=5000 \
        [--ibc_config=particle_ibc_dfo|particle_ibc_langevin] [--schedule=cpu|original]

trains the IBC config named by `--ibc_config` (default `particle_ibc_dfo`, the one that fits a
CPU) and `particle_mse`, both with their `cpu` schedule, per dimension with the step count
overridden by `--num_steps` (the paper's schedule is 100 k / 50 k steps; see docs/particle.md),
then writes `experiments/results/particle_sweep.{md,csv,png}` (each via tmp file + rename).
Runs already finished (a `results.json` in their run directory) are reused.

Rows are labelled by config (`ibc_dfo`, `ibc_langevin`, `mse`). The table accumulates: rows of
`particle_sweep.csv` for another label, or a dimension this sweep does not run, are kept (the
Langevin sweep is printed beside the DFO one without retraining DFO); a row this sweep runs
replaces the old one.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time

from absl import flags

from ibc_jax import cli
from ibc_jax.io import atomic_write

MSE_CONFIG = "particle_mse"
COLUMNS = ("agent", "config", "dim", "success", "avg_final_dist_second_goal", "steps", "train_s", "eval_s",
           "eval_episodes")


def run_one(config_name: str, dim: int, num_steps: int, eval_episodes: int, root_dir: str,
            dataset_path: str, schedule: str = "cpu") -> dict:
    """Trains + evaluates `experiments/configs/<config_name>.py:<schedule>` on `dim`; a run whose
    `results.json` exists is reused, not retrained."""
    import importlib

    from experiments.particle import pipeline

    config = importlib.import_module(f"experiments.configs.{config_name}").get_config(schedule)
    num_steps = num_steps or config.train.num_steps  # 0: the schedule's own step count
    suffix = "" if schedule == "cpu" else f"_{schedule}"
    workdir = os.path.join(root_dir, config_name, f"dim_{dim}_steps_{num_steps}{suffix}")
    done = os.path.join(workdir, "results.json")
    if os.path.isfile(done):
        with open(done) as f:
            return json.load(f)
    config.data.dim = dim
    config.data.dataset_path = dataset_path
    config.train.num_steps = num_steps
    config.train.checkpoint_every = 0
    config.eval.num_episodes = eval_episodes
    return pipeline.train_eval(config, workdir, progress=False)


def _atomic(path: str, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data), binary=True)


def write_outputs(rows: list[dict], out_dir: str, note: str) -> None:
    os.makedirs(out_dir, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, COLUMNS, restval="")
    writer.writeheader()
    writer.writerows(rows)
    _atomic(os.path.join(out_dir, "particle_sweep.csv"), buf.getvalue().encode())
    lines = [f"# Particle sweep: success vs dimension\n\n{note}\n",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(str(r.get(c, "")) for c in COLUMNS) + " |" for r in rows]
    _atomic(os.path.join(out_dir, "particle_sweep.md"), ("\n".join(lines) + "\n").encode())

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for agent in sorted({r["agent"] for r in rows}):
        rs = sorted((r for r in rows if r["agent"] == agent), key=lambda r: r["dim"])
        ax.plot([r["dim"] for r in rs], [r["success"] for r in rs], "o-",
                label=agent.upper().replace("_", " "))
    ax.set_xscale("log", base=2)
    ax.set_xlabel("dimension")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.legend()
    ax.set_title("N-D particle (CPU schedule)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    _atomic(os.path.join(out_dir, "particle_sweep.png"), buf.getvalue())


def label(config_name: str) -> str:
    """`particle_ibc_langevin` -> `ibc_langevin`, `particle_mse` -> `mse`."""
    return config_name.removeprefix("particle_")


def read_table(out_dir: str) -> list[dict]:
    """The rows of an existing `particle_sweep.csv` (numbers parsed), [] if there is none."""
    path = os.path.join(out_dir, "particle_sweep.csv")
    if not os.path.isfile(path):
        return []
    with open(path) as f:
        reader = csv.DictReader(f)
        missing = {"agent", "dim", "success"} - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path}: not a sweep table, columns {sorted(missing)} missing")
        rows = []
        for line, r in enumerate(reader, start=2):
            try:
                rows.append({c: (r.get(c) if c in ("agent", "config") else
                                 float(r[c]) if c in ("success", "avg_final_dist_second_goal",
                                                      "train_s", "eval_s") else int(r[c]))
                             for c in COLUMNS if r.get(c) not in (None, "")})
            except ValueError as e:
                raise ValueError(f"{path}:{line}: {e}") from e
    return rows


def merged(old: list[dict], new: list[dict]) -> list[dict]:
    """`old` rows not replaced by a (agent, dim) of `new`, then `new`; sorted by dim, agent."""
    done = {(r["agent"], r["dim"]) for r in new}
    rows = [r for r in old if (r["agent"], r["dim"]) not in done] + new
    return sorted(rows, key=lambda r: (r["dim"], r["agent"]))


def sweep(dims, agents, ibc_config: str, num_steps: int, eval_episodes: int, root_dir: str,
          dataset_path: str, out_dir: str, schedule: str = "cpu") -> list[dict]:
    """Runs every (dimension, agent), rewriting the table and plot after each (merged with the
    rows already there, see the module docstring); returns this sweep's rows."""
    rows = []
    start = time.time()
    config_names = {"ibc": ibc_config, "mse": MSE_CONFIG}
    bad = [a for a in agents if a not in config_names]
    if bad:
        raise ValueError(f"--agents: unknown agent(s) {bad}; choose from {sorted(config_names)}")
    try:
        dims = [int(d) for d in dims]
    except ValueError as e:
        raise ValueError(f"--dims must be integers, got {list(dims)}") from e
    if any(d < 1 for d in dims):
        raise ValueError(f"--dims must be >= 1, got {dims}")
    old = read_table(out_dir)
    for dim in dims:
        for agent in agents:
            r = run_one(config_names[agent], dim, num_steps, eval_episodes, root_dir,
                        dataset_path, schedule)
            rows.append({
                "agent": label(config_names[agent]),
                "config": f"{config_names[agent]}:{schedule}", "dim": dim,
                "success": round(r["eval/success"], 3),
                "avg_final_dist_second_goal": round(r["eval/avg_final_dist_second_goal"], 4),
                "steps": r["steps"], "train_s": r["train_s"], "eval_s": r["eval_s"],
                "eval_episodes": r["eval_episodes"],
            })
            print(rows[-1], flush=True)
            note = (f"Each row names its config and schedule; `steps` is its training steps, "
                    f"`eval_episodes` its evaluation episodes (the paper trains 100 k IBC / 50 k "
                    f"MSE steps). Last sweep: `{ibc_config}:{schedule}` and "
                    f"`{MSE_CONFIG}:{schedule}`, wall time so far {time.time() - start:.0f} s.")
            write_outputs(merged(old, rows), out_dir, note)
    return rows


def define_flags() -> None:
    """Defined only when run as a script: importing this module (tests) next to other scripts
    with the same flag names (`ibc_config`, `root_dir`, …) must not clash."""
    flags.DEFINE_list("dims", ["1", "2", "4", "8", "16", "32"], "Task dimensions.")
    flags.DEFINE_list("agents", ["ibc", "mse"], "Agents to compare (ibc, mse).")
    flags.DEFINE_integer("num_steps", 5000, "Training steps per run; 0 = the schedule's own.")
    flags.DEFINE_enum("schedule", "cpu", ["cpu", "original", "tiny"], "Config schedule.")
    flags.DEFINE_integer("eval_episodes", 50, "Evaluation episodes per run.")
    flags.DEFINE_string("root_dir", "ibc_logs/sweep", "Where the runs go.")
    flags.DEFINE_string("dataset_path", "data/tfds", "TFDS data dir.")
    flags.DEFINE_string("out_dir", "experiments/results", "Where the table and plot go.")
    flags.DEFINE_enum("ibc_config", "particle_ibc_dfo",
                      ["particle_ibc_dfo", "particle_ibc_langevin", "particle_ibc_best"],
                      "Config file (experiments/configs/<name>.py) of the IBC runs.")


def main(argv):
    del argv
    f = flags.FLAGS
    sweep(f.dims, f.agents, f.ibc_config, f.num_steps, f.eval_episodes, f.root_dir,
          f.dataset_path, f.out_dir, f.schedule)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
