"""The design study: one-change variants of a design, generated from its parts, trained and
evaluated on every cell, one `rows.jsonl` per variant, and the study table (docs/gaze_study.md).

    python -m experiments.gaze.study --config=experiments/configs/gaze.py:run \
        --config.task.folds=0,1 --base=facilitator --out=experiments/results/gaze_study
    python -m experiments.gaze.study --table experiments/results/gaze_study/*.jsonl

`--base`: a design of experiments/configs/gaze_designs.py; the study runs it, the paper's
protocol and `gaze_designs.ablations(base)` (each swapping one part); `--designs=a,b`: only
those. `--table`: only print the
table of existing rows files. One line per (design, agent, fold), averaged over facilitator
labels: ASM, ASM reached, R² pitch / yaw, per-episode SPARC pitch / yaw with the human's, SPARC
of the joined profiles (yaw), dwell-time and shift-amplitude Wasserstein-1, shifts per episode,
the timing error of the shifts (the frames by which the half-way crossing of start → goal misses
the human's, beside a constant crossing's: `metrics.timing_error`),
the fraction of participant-speech frames spent looking at a speaker (the human's in the last
line), train and evaluation seconds (summed over labels).
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
from absl import flags

from experiments.configs import gaze_designs
from ibc_jax import cli
from ibc_jax.errors import UserError

COLUMNS = (("asm", 2), ("asm_reached", 2), ("r2_pitch", 2), ("r2_yaw", 2), ("sparc_pitch", 2),
           ("sparc_yaw", 2), ("sparc_joined_yaw", 1), ("dwell_w1_s", 2),
           ("shift_amp_w1_rad", 2), ("shifts_per_episode", 1), ("timing_mae_frames", 1),
           ("timing_constant_mae_frames", 1), ("speaker_gaze", 2))
SUMMED = ("train_s", "eval_s")


def load(paths) -> list[dict]:
    rows = []
    for path in paths:
        with open(path) as f:
            rows += [json.loads(line) for line in f if line.strip()]
    return rows


def _mean(rows, key):
    vals = [np.nan if r.get(key) is None else float(r[key]) for r in rows]
    return float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")


def summarise(rows: list[dict]) -> dict:
    """`{(design, agent, fold): {metric: mean over types}}` (train / eval s: summed)."""
    out = {}
    order = list(gaze_designs.all_designs())
    keys = sorted({(r.get("design", "paper"), r["agent"], r["fold"]) for r in rows
                   if r.get("design") != "scripted"},
                  key=lambda k: (order.index(k[0]) if k[0] in order else 99, k[0], k[1], k[2]))
    for d, a, fold in keys:
        rs = [r for r in rows if r.get("design", "paper") == d and r["agent"] == a
              and r["fold"] == fold]
        v = {k: _mean(rs, k) for k, _ in COLUMNS}
        v.update({k: float(sum(r.get(k, 0) for r in rs)) for k in SUMMED})
        for k in ("sparc_pitch_human", "sparc_yaw_human", "speaker_gaze_human",
                  "shifts_per_episode_human", "sparc_joined_yaw_human"):
            v[k] = _mean(rs, k)
        v["types"] = len(rs)
        out[(d, a, fold)] = v
    return out


def _f(x, nd):
    return "–" if not np.isfinite(x) else f"{x:.{nd}f}"


def markdown(rows: list[dict]) -> str:
    s = summarise(rows)
    lines = ["| design | agent | fold | ASM | reached | R² pitch | R² yaw | SPARC pitch (human) | "
             "SPARC yaw (human) | SPARC joined yaw | dwell W1 s | shift W1 rad | shifts/ep | "
             "timing MAE frames (constant's) | looks at speaker | train s | eval s |",
             "|" + "---|" * 17]
    for (d, a, fold), v in s.items():
        lines.append(
            f"| {d} | {a.upper()} | {fold} | {_f(v['asm'], 2)} | {_f(v['asm_reached'], 2)} | "
            f"{_f(v['r2_pitch'], 2)} | {_f(v['r2_yaw'], 2)} | {_f(v['sparc_pitch'], 2)} "
            f"({_f(v['sparc_pitch_human'], 2)}) | {_f(v['sparc_yaw'], 2)} "
            f"({_f(v['sparc_yaw_human'], 2)}) | {_f(v['sparc_joined_yaw'], 1)} | "
            f"{_f(v['dwell_w1_s'], 2)} | {_f(v['shift_amp_w1_rad'], 2)} | "
            f"{_f(v['shifts_per_episode'], 1)} | {_f(v['timing_mae_frames'], 1)} "
            f"({_f(v['timing_constant_mae_frames'], 1)}) | {_f(v['speaker_gaze'], 2)} | "
            f"{v['train_s']:.0f} | {v['eval_s']:.0f} |")
    for fold in sorted({k[2] for k in s}):
        h = [v for k, v in s.items() if k[2] == fold]
        m = lambda key, h=h: float(np.nanmean([v[key] for v in h]))
        lines.append(f"| human | | {fold} | 1 | 1 | 1 | 1 | {_f(m('sparc_pitch_human'), 2)} | "
                     f"{_f(m('sparc_yaw_human'), 2)} | {_f(m('sparc_joined_yaw_human'), 1)} | "
                     f"0 | 0 | {_f(m('shifts_per_episode_human'), 1)} | 0 | "
                     f"{_f(m('speaker_gaze_human'), 2)} | | |")
    return "\n".join(lines) + "\n"


def compact(rows: list[dict]) -> str:
    """One line per design: IBC · MSE, means over folds (ASM per fold too)."""
    s = summarise(rows)
    folds = sorted({k[2] for k in s})
    human = {key: float(np.nanmean([v[key] for v in s.values()]))
             for key in ("sparc_pitch_human", "sparc_yaw_human", "speaker_gaze_human")}
    lines = [f"| design | ASM IBC · MSE (folds {' / '.join(map(str, folds))}) | reached IBC · MSE | "
             "R² IBC · MSE (pitch / yaw) | SPARC IBC · MSE (pitch / yaw; human "
             f"{human['sparc_pitch_human']:.2f} / {human['sparc_yaw_human']:.2f}) | dwell W1 s "
             "IBC · MSE | looks at speaker IBC · MSE (human "
             f"{human['speaker_gaze_human']:.2f}) | train + eval s |", "|" + "---|" * 8]
    designs = list(dict.fromkeys(k[0] for k in s))
    for d in designs:
        per = {a: [s[(d, a, f)] for f in folds if (d, a, f) in s] for a in ("ibc", "mse")}
        if not per["ibc"] or not per["mse"]:
            continue
        def m(a, key, per=per):
            return float(np.nanmean([v[key] for v in per[a]]))

        def pair(key, nd=2, m=m):
            return f"{_f(m('ibc', key), nd)} · {_f(m('mse', key), nd)}"

        asm = " · ".join(" / ".join(_f(v["asm"], 2) for v in per[a]) for a in ("ibc", "mse"))
        r2 = " · ".join(f"{_f(m(a, 'r2_pitch'), 2)} / {_f(m(a, 'r2_yaw'), 2)}"
                        for a in ("ibc", "mse"))
        sparc = " · ".join(f"{_f(m(a, 'sparc_pitch'), 2)} / {_f(m(a, 'sparc_yaw'), 2)}"
                           for a in ("ibc", "mse"))
        secs = sum(v["train_s"] + v["eval_s"] for a in per for v in per[a])
        lines.append(f"| `{d}` | {asm} | {pair('asm_reached')} | {r2} | {sparc} | "
                     f"{pair('dwell_w1_s')} | {pair('speaker_gaze')} | {secs:.0f} |")
    return "\n".join(lines) + "\n"


def run_study(config, base: str, out: str, designs=None) -> list[str]:
    """Runs `paper`, `base` and its ablations (or only `designs`, names of
    gaze_designs.all_designs()) on every cell of `config`; writes one `<out>/<design>.jsonl` per
    design; returns the paths."""
    from data_prep.gaze.tfds import cells as dataset_cells
    from experiments.gaze import pipeline
    from experiments.gaze.settings import TaskSettings

    if base not in gaze_designs.DESIGNS:
        raise UserError(f"--base={base!r}: not a design of experiments/configs/"
                            f"gaze_designs.py ({sorted(gaze_designs.DESIGNS)})")
    settings = TaskSettings.from_config(config.task)
    builder = pipeline.write_shards(settings)
    cells = [(label, fold) for label, fold in dataset_cells(builder)
             if settings.runs_label(label) and fold in settings.folds]
    paths = []
    for design in designs or ["paper", base, *gaze_designs.ablations(base)]:
        rows = []
        for label, fold in cells:
            for agent in ("ibc", "mse"):
                rows.append(pipeline.train_eval(config[agent], settings, builder, label, fold,
                                                design))
                cli.note(f"{design} {agent} {label} fold {fold}: ASM {rows[-1]['asm']:.2f}")
        path = os.path.join(out, f"{design}.jsonl")
        from experiments.gaze.report import write_text

        write_text(path, "".join(json.dumps(pipeline.json_row(r), default=float,
                                            allow_nan=False) + "\n" for r in rows))
        paths.append(path)
    return paths


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze.py:run",
                           "Gaze config: the task's settings and both agents', one schedule.")
    flags.DEFINE_string("base", "facilitator", "The design whose one-change ablations to run.")
    flags.DEFINE_string("out", "experiments/results/gaze_study", "Rows files go here.")
    flags.DEFINE_bool("compact", False, "One line per design (IBC · MSE side by side).")
    flags.DEFINE_list("designs", [], "Only these designs (instead of paper, --base and its "
                      "ablations), in this order.")


def main(_):
    f = flags.FLAGS
    cli.quiet_libraries()
    if f.designs:
        gaze_designs.names(f.designs)  # each checked before anything runs
    paths = run_study(f.config, f.base, f.out, f.designs)
    rows = load(paths)
    sys.stdout.write(compact(rows) if f.compact else markdown(rows))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--table":
        args = sys.argv[2:]
        if args and args[0] == "--compact":
            sys.stdout.write(compact(load(args[1:])))
        else:
            sys.stdout.write(markdown(load(args)))
    else:
        define_flags()
        cli.run(main)
