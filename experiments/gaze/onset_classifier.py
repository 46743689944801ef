"""What a network can learn of *when* the human shifts, from the policy's own observation.

The learned decisive policies time their shifts no better than a constant (docs/gaze_study.md
§D10), while the simulator's posterior reads 3 frames from the same observation. This script
asks whether the timing is learnable from the observation of a design (default
`decisive_medoid_mode`'s: start, goal, time to go, speech, speech age, start velocity, the
others' gaze) by the most direct learner: a classifier of the frame C on which the human's
gaze covers half of start → goal (`evaluation.crossing_frames`, what the timing metric compares;
C ∈ {0, …, 49, never}: 51 classes — an exhaustive energy over C, trained with every frame as a
counter-example), an MLP trained by cross-entropy weighted by the squared start → goal distance
(R²'s weights) on the training pairs of each `table` cell. A causal stopping rule acts on it:
on frame k the policy launches one minimum-jerk shift start → goal (`primitives.ShiftTiming`,
0.003 rad of micro-motion), whose half-way point comes d/2 frames after its onset (d its
duration), when P(C ≤ k + d/2 | observation at k) reaches a threshold (`--thresholds`); beside it, the shift
timed on the training episodes' median C (a constant) and on the human's own C (the oracle).

    python -m experiments.gaze.onset_classifier [--seeds=0,1] [--steps=1000] [--features=design]
        [--thresholds=0.5] [--training_fit] [--history=none|shift|turn|both] [--out=table.md]

`--history` adds what the session held before the episode's first frame, which the episode's
observation lacks (docs/gaze_study.md §D14): the seconds since the facilitator's head last moved
fast (`shift`, what the live facilitator's `since_shift` tracks) and since the latest turn start
(`turn`, `turn_timing.turn_starts`), each clipped at `HISTORY_CLIP_S`, as a fraction of it
and as its log.

Per cell (facilitator label × fold, the `table` schedule's 256 evaluation episodes of
`experiments.gaze.run`), averaged over folds, then labels; R² and timing as in every report.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

from data_prep.gaze.table import read_table
from data_prep.gaze.windows import session_stream
from experiments.configs import gaze as gaze_config
from experiments.configs import gaze_designs
from experiments.gaze import pipeline, settings
from experiments.gaze.settings import TaskSettings
from ibc_jax import io
from ibc_jax.tasks.gaze import evaluation, onset, primitives, shifts, turn_timing
from ibc_jax.tasks.gaze.design import training_data
from ibc_jax.tasks.gaze.episodes import Episodes

NUM_CLASSES = onset.NUM_CLASSES               # crossing frames 0 … 49 and "never" (50)

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_string("design", "decisive_medoid_mode",
                        "Whose observation the classifier sees.")
    flags.DEFINE_list("seeds", ["0"], "Training seeds.")
    flags.DEFINE_integer("steps", 1000, "AdamW steps per cell.")
    flags.DEFINE_integer("batch", 512, "Pairs per step.")
    flags.DEFINE_integer("width", 256, "Hidden units per layer (two layers).")
    flags.DEFINE_list("thresholds", ["0.5"], "Launch when P(C <= k + d/2 | observation at k) "
                      "reaches it (one row per threshold).")
    flags.DEFINE_string("labels", "", "Facilitator labels (comma-separated; '' = every label).")
    flags.DEFINE_enum("features", "design", ["design", "relative", "relative_no_gaze"],
                      "What the classifier sees: the design's observation as it is; `relative`: "
                      "without absolute directions (the goal from the head, the velocity, the "
                      "participants' gaze and mask, the cues); `relative_no_gaze`: that without "
                      "the participants' gaze.")
    flags.DEFINE_enum("history", "none", list(HISTORY_CUES),
                      "Also the session's history before frame 0: seconds since the head last "
                      "moved fast (`shift`), since the latest turn start (`turn`), `both`.")
    flags.DEFINE_bool("training_fit", False, "Also score the classifiers on as many of the "
                      "training episodes (drawn with the evaluation seed).")
    flags.DEFINE_list("extra_corpus_seeds", [], "Each cell also trains on the 16 sessions of "
                      "the simulated corpus drawn with each of these seeds (> 0: new "
                      "conversations of the default corpus' layouts) of the cell's label; the "
                      "evaluation episodes stay the same.")
    flags.DEFINE_string("out", "", "Also write the summary table to this markdown file.")


HISTORY_CUES = {"none": (), "shift": ("shift",), "turn": ("turn",), "both": ("shift", "turn")}
HISTORY_CLIP_S = 8.0


def history_tracks(table, clip_s: float = HISTORY_CLIP_S) -> dict:
    """`{"shift": [T], "turn": [T]}` s, per frame of a gaze table: since the facilitator's head
    last moved fast and since the latest turn start (`turn_timing.session_history` of its
    gap-filled session stream), each clipped at `clip_s`."""
    return turn_timing.session_history(session_stream(table), clip_s)


def history_features(eps, tracks: dict, cues, clip_s: float = HISTORY_CLIP_S) -> np.ndarray:
    """`[E, 2 · len(cues)]`: each cue's value on every episode's first frame (`tracks[session]`
    from `history_tracks`) as a fraction of `clip_s` and as log(s + 1 / fps)."""
    cols = []
    for cue in cues:
        v = np.array([tracks[name][cue][start] for name, start in zip(eps.session, eps.start,
                                                                       strict=True)])
        cols += [v / clip_s, np.log(v + 1.0 / eps.fps)]
    return np.stack(cols, -1) if cols else np.zeros((len(eps), 0))


def tag_sessions(eps, seed: int):
    """`eps` with its session names tagged `<name>@seed<seed>`, as the pipeline's extra shards
    name them: the corpora of other seeds reuse the default corpus' names for other
    conversations."""
    return dataclasses.replace(eps, session=np.array([f"{n}@seed{seed}" for n in eps.session]))


def crossing_classes(eps) -> np.ndarray:
    """`[E]` int: the human's crossing frame (`onset.crossing_classes`; 50: never)."""
    return onset.crossing_classes(eps.fac, eps.goal)


def train(obs: np.ndarray, labels: np.ndarray, weights: np.ndarray, key, steps: int,
          batch: int, width: int):
    """`onset.fit` (AdamW on the weighted InfoNCE over every frame, one `jit`); returns
    `apply(obs) -> log-probabilities` and the losses."""
    model, losses = onset.fit(obs, labels, weights, key, steps, batch, width)
    return jax.jit(lambda o: onset.log_probs(model, o)), losses


def durations(eps) -> np.ndarray:
    """`[E]` frames of a minimum-jerk shift start → goal (`primitives.ShiftTiming`)."""
    amp = np.linalg.norm(eps.goal - eps.fac[:, 0], axis=-1)
    return np.ceil(primitives.ShiftTiming().frames(amp, eps.fps))


def stopping_onsets(log_probs: np.ndarray, half: np.ndarray, threshold: float) -> np.ndarray:
    """`[E]` the first frame k with P(C ≤ k + half | observation at k) ≥ `threshold`
    (`log_probs [E, K, NUM_CLASSES]` from the frames k = 0 … K − 1, `half [E]` frames from a
    shift's onset to its half-way point); 99 where none does."""
    cdf = np.cumsum(np.exp(log_probs), axis=-1)                          # [E, K, C]
    k = np.arange(log_probs.shape[1])
    c = np.clip(k[None] + np.round(half)[:, None], 0, NUM_CLASSES - 1).astype(int)   # [E, K]
    due = np.take_along_axis(cdf, c[..., None], axis=-1)[..., 0] >= threshold
    return np.where(due.any(1), np.argmax(due, 1), 99).astype(float)


def one_shift(eps, onsets: np.ndarray, sigma: float = 0.003, seed: int = 1) -> np.ndarray:
    """`[E, 50, 2]` one minimum-jerk shift start → goal launched on `onsets [E]` (or at the
    last frame that still lands by frame 49), with N(0, σ²) per frame and axis after frame 0."""
    x0, goal, dur = eps.fac[:, 0], eps.goal, durations(eps)
    start = np.minimum(onsets, shifts.LAST_FRAME - dur)
    k = np.arange(eps.fac.shape[1])[None]
    traj = primitives.shift_position(x0[:, None], goal[:, None], start[:, None], dur[:, None], k)
    traj = traj + sigma * np.random.default_rng(seed).standard_normal(traj.shape)
    traj[:, 0] = x0
    return traj


KEYS = ("r2_pitch", "r2_yaw", "timing_mae_frames", "timing_constant_mae_frames",
        "timing_correlation", "shifts_per_episode")


def relative_features(obs: np.ndarray, layout, participants: bool = True) -> np.ndarray:
    """`[..., F]` from design observations `obs [..., HISTORY · layout.dim]`: per frame of the
    history the goal from the head (rad), the velocity, the participants' gaze (unless
    `participants` is False) and mask, and every cue — no absolute direction, which names a
    seat of one session's layout rather than anything that carries to another session."""
    d = layout.dim
    cues = [n for n, _ in layout.fields if n not in ("gaze", "velocity", "goal", "participants",
                                                     "mask")]
    out = []
    for h in range(obs.shape[-1] // d):
        x = obs[..., h * d:(h + 1) * d]
        part = [layout.get(x, "goal") - layout.get(x, "gaze"), layout.get(x, "velocity")]
        part += [layout.get(x, "participants")] if participants else []
        part += [layout.get(x, "mask")] + [layout.get(x, n) for n in cues]
        out.append(np.concatenate(part, axis=-1))
    return np.concatenate(out, axis=-1)


def observations(design, eps, features: str, history=None) -> np.ndarray:
    """`[E · 49, F]` what the classifier sees on `eps` (`--features`), with `history [E, H]`
    (`history_features`) appended to every frame of its episode."""
    obs = training_data(design, eps)[0]["observation"]
    if features != "design":
        obs = relative_features(obs, design.layout, participants=features == "relative")
    if history is None or history.shape[1] == 0:
        return obs
    return np.concatenate([obs, np.repeat(history, len(obs) // len(eps), 0).astype(obs.dtype)],
                          -1)


def corpus_seeds(values) -> list[int]:
    """`--extra_corpus_seeds` as integers ≥ 1 (`settings.corpus_seeds`, errors naming the
    flag)."""
    return list(settings.corpus_seeds(values, "--extra_corpus_seeds"))


def extra_sessions(seed: int, num_frames: int, stride: int, max_gap: int,
                   tracks: dict | None = None) -> dict:
    """`{facilitator label: [Episodes]}` of the 16 simulated sessions drawn with `seed`
    (`simulator.default_corpus`; another seed than the corpus' own 0 makes other
    conversations of the same seat layouts and styles), cut as the task cuts its shards: the
    episodes `task.extra_corpus_seeds` adds to a cell's training (`pipeline.extra_episodes`),
    here at the simulator's full precision rather than read back from tables. Sessions are
    named `<name>@seed<seed>` (`tag_sessions`); with `tracks` (a dict) their `history_tracks`
    are added to it."""
    from data_prep.gaze.simulator import default_corpus
    from data_prep.gaze.windows import make_episodes

    out: dict[str, list] = {}
    for name, table, _ in default_corpus(num_frames, seed=seed):
        eps, _ = make_episodes(table, stride=stride, max_gap=max_gap)
        out.setdefault(table.facilitator_type, []).append(tag_sessions(eps, seed))
        if tracks is not None:
            tracks[f"{name}@seed{seed}"] = history_tracks(table)
    return out


def cell_rows(design, train_eps, test_eps, seeds, steps, batch, width, thresholds,
              fit_eps=None, features="design", history=None):
    """`{policy: score}` on one cell's evaluation episodes `test_eps`; with `fit_eps` (some of
    the training episodes) the classifiers' rows on those as well (how much of what they learn
    holds on sessions they were not trained on). `history`: `(cues, {session: tracks})`
    (`history_features`) for the classifier to see beside the observation."""
    cue = ((lambda eps: None) if history is None or not history[0]
           else (lambda eps: history_features(eps, history[1], history[0])))
    train_obs = observations(design, train_eps, features, cue(train_eps))
    frames = train_eps.fac.shape[1] - 1
    classes = crossing_classes(train_eps)
    labels, weights = np.repeat(classes, frames), np.repeat(onset.squared_distances(train_eps), frames)
    big = onset.squared_distances(train_eps) >= evaluation.TIMING_MIN_AMPLITUDE ** 2
    median = float(np.median(classes[big]))
    half = durations(test_eps) / 2
    rows = {"a shift timed on the training episodes' median crossing":
            evaluation.score(one_shift(test_eps, np.full(len(test_eps), median) - half),
                             test_eps),
            "a shift timed on the human's own crossing (oracle)":
            evaluation.score(one_shift(test_eps, crossing_classes(test_eps) - half), test_eps)}
    sets = {"": test_eps, **({" (training episodes)": fit_eps} if fit_eps is not None else {})}
    set_obs = {suffix: jnp.asarray(observations(design, eps, features, cue(eps))
                                   .reshape(len(eps), frames, -1))
               for suffix, eps in sets.items()}
    for seed in seeds:
        apply, losses = train(train_obs, labels, weights, jax.random.PRNGKey(seed), steps,
                              batch, width)
        for suffix, eps in sets.items():
            log_probs = np.asarray(apply(set_obs[suffix]))
            for th in thresholds:
                name = f"classifier, P >= {th:g}, seed {seed}{suffix}"
                rows[name] = evaluation.score(
                    one_shift(eps, stopping_onsets(log_probs, durations(eps) / 2, th)), eps)
                rows[name]["final_loss"] = float(losses[-200:].mean())
    return rows


def main(_):
    config = gaze_config.get_config("table")
    config.task.labels = FLAGS.labels
    s = TaskSettings.from_config(config.task)
    design = gaze_designs.get(FLAGS.design).gaze
    extra_seeds = corpus_seeds(FLAGS.extra_corpus_seeds)
    from data_prep.gaze.tfds import cells as dataset_cells

    builder = pipeline.write_shards(s)
    cells = [(lab, f) for lab, f in dataset_cells(builder) if s.runs_label(lab) and f in s.folds]
    per_label: dict[str, list[dict]] = {}
    t0 = time.time()
    extra: dict[str, list] = {}
    tracks: dict = {}
    cues = HISTORY_CUES[FLAGS.history]
    for seed in extra_seeds:
        for label, eps in extra_sessions(seed, s.num_frames, s.stride, s.max_gap,
                                         tracks if cues else None).items():
            extra.setdefault(label, []).extend(eps)
    if cues:
        for path in sorted(glob.glob(os.path.join(s.corpus_dir, "*.csv"))):
            table = read_table(path)
            tracks[table.name] = history_tracks(table)
    for label, fold in cells:
        train_eps, test_eps = pipeline.load_fold(builder, label, fold)
        if extra:
            train_eps = Episodes.concatenate([train_eps] + extra.get(label, []))
        test_eps = pipeline.eval_subset(test_eps, s.eval_episodes, s.eval_seed)
        rows = cell_rows(design, train_eps, test_eps, [int(x) for x in FLAGS.seeds],
                         FLAGS.steps, FLAGS.batch, FLAGS.width,
                         [float(x) for x in FLAGS.thresholds],
                         pipeline.eval_subset(train_eps, s.eval_episodes, s.eval_seed)
                         if FLAGS.training_fit else None, FLAGS.features,
                         (cues, tracks) if cues else None)
        per_label.setdefault(label, []).append(rows)
        for name, r in rows.items():
            print(f"{label} fold {fold} | {name} | R² {r['r2_pitch']:.3f} / {r['r2_yaw']:.3f} | "
                  f"timing {r['timing_mae_frames']:.2f} (constant "
                  f"{r['timing_constant_mae_frames']:.2f}) | {time.time() - t0:.0f} s",
                  flush=True)
    lines = summary(per_label, title=(
        f"{FLAGS.design}'s observation ({FLAGS.features}"
        + (f", history before frame 0: {FLAGS.history}" if cues else "") + "), "
        + (f"+ the corpora of seeds {','.join(FLAGS.extra_corpus_seeds)}, " if extra else "")
        + f"{FLAGS.steps} steps, width {FLAGS.width}, seeds "
        f"{','.join(FLAGS.seeds)}; averaged over folds, then labels; {time.time() - t0:.0f} s"))
    print("\n" + "\n".join(lines))
    if FLAGS.out:
        command = "python -m experiments.gaze.onset_classifier " + " ".join(sys.argv[1:])
        io.atomic_write(FLAGS.out, lambda f: f.write("\n".join([f"`{command}`", ""] + lines)
                                                      + "\n"))


def summary(per_label: dict[str, list[dict]], title: str) -> list[str]:
    """Markdown lines: `title`, then one row per policy of `per_label[label][cell][policy]`,
    each figure averaged over a label's cells, then over labels."""
    names = list(next(iter(per_label.values()))[0])
    lines = [title, "", "| policy | R² pitch / yaw | timing MAE (frames) | constant's | "
             "correlation | shifts / episode |", "|---|---|---|---|---|---|"]
    for name in names:
        m = {k: np.mean([np.mean([c[name][k] for c in cs]) for cs in per_label.values()])
             for k in KEYS}
        lines.append(f"| {name} | {m['r2_pitch']:.3f} / {m['r2_yaw']:.3f} | "
                     f"{m['timing_mae_frames']:.2f} | {m['timing_constant_mae_frames']:.2f} | "
                     f"{m['timing_correlation']:.2f} | {m['shifts_per_episode']:.2f} |")
    return lines

if __name__ == "__main__":
    define_flags()
    app.run(main)
