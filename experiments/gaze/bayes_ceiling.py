"""The best R² any policy can reach on the simulator, and the human drawn again
(docs/gaze_study.md §D8): NumPy, no training.

On every held-out episode of `paper_2fold`'s folds, the simulator's own posterior of the
facilitator's head (`data_prep.gaze.sim_posterior`: privileged, or with `--causal` what a
causal policy can know) scored as the tables score a policy, beside the scripted baselines:

* the posterior mean, from each of two independent halves of the samples and from both, and
  extrapolated to infinitely many (the error of a mean of M samples falls as 1 / M). A policy's
  information is a part of the posterior's, so (tower property) no policy's expected squared
  error on any frame is below the mean's: its R² (pooled, on displacements from frame 0) bounds
  every policy's, up to Monte Carlo error;
* the most typical human path (the plausible sample nearest the mean: a fixed path's expected
  squared error is its distance to the mean plus the variance) and the best single shift start
  → goal (`nearest_single_shift`);
* a re-drawn human: one path drawn from the posterior, the simulator's facilitator drawn again
  given what is known (its expected squared error is twice the posterior's variance, so its R²
  is about 2 R²* − 1).

`--causal` computes the causal posterior on frames 0, 4, …, 48, 49 (`CAUSAL_FRAMES`, weighted
to estimate the R² on every frame) and the open-loop posterior of a plan made on frame 0 on
every frame — given the session's turns before frame 0, and given only who speaks on frame 0
(what an episode's observation holds; the turns before drawn) — beside the privileged rows on
the same episodes; and paths between the open-loop typical path and mean (hedged, gated, with
micro-motion; docs/gaze_study.md §D15).

    python -m experiments.gaze.bayes_ceiling [--num_samples=2048] [--max_episodes=0] [--causal]
"""

from __future__ import annotations

import os

import numpy as np
from absl import flags

from data_prep.gaze import simulator
from data_prep.gaze.sim_posterior import Session, causal_posterior, posterior
from data_prep.gaze.windows import make_episodes
from ibc_jax import cli
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_jsonl, atomic_write, check_writable
from ibc_jax.tasks.gaze import evaluation, primitives
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH, Episodes

FOLDS = {0: ("s01", "s04", "s06"), 1: ("s02", "s05")}  # what paper_2fold holds out


def held_out(fold: int):
    """`[(name, facilitator type, Session, Episodes)]` of `fold`'s held-out sessions (the
    default corpus, 30,000 frames each), every stride-10 episode, as the whole-set evaluation."""
    out = []
    for i, (name, p, ft) in enumerate(simulator.CORPUS):
        if name.startswith(FOLDS[fold]):
            cfg = simulator.SimConfig(num_people=p, num_frames=30_000, facilitator_type=ft)
            table, _ = simulator.simulate_session(cfg, seed=i, name=name)
            eps, _ = make_episodes(table, stride=10)
            out.append((name, ft, Session.replay(cfg, i), eps))
    return out


def ceiling_paths(ses: Session, eps: Episodes, rng, m: int, batch: int = 8) -> dict:
    """`{name: [E, 50, 2]}` (rad, the head's sway and, for draws, the estimator's noise added):
    the posterior mean from each of two independent halves of `m` samples and from both, the
    most typical and a drawn human path (half A); frame 0 is the recorded start, and frame 49
    the goal for the means. Also `"var"` (the posterior's, half A) and `"ess" [E]`."""
    start = np.asarray(eps.start)
    prev = eps.fac[:, 0] - eps.vel[:, 0] / eps.fps
    parts = {k: [] for k in ("a", "b", "var", "typical", "drawn", "ess")}
    for lo in range(0, len(eps), batch):
        sl = slice(lo, lo + batch)
        post_a, post_b = (posterior(ses, start[sl], prev[sl], eps.fac[sl, 0], eps.goal[sl], rng,
                                    m) for _ in range(2))
        parts["a"].append(post_a.mean)
        parts["b"].append(post_b.mean)
        parts["var"].append(post_a.var)
        parts["typical"].append(post_a.typical)
        parts["drawn"].append(post_a.drawn)
        parts["ess"].append(post_a.ess)
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    sway = ses.draws.sway[start[:, None] + np.arange(EPISODE_LENGTH)]
    out = {"posterior mean, half A": cat["a"] + sway, "posterior mean, half B": cat["b"] + sway}
    out["posterior mean"] = (out["posterior mean, half A"] + out["posterior mean, half B"]) / 2
    for k in out:
        out[k][:, 0], out[k][:, -1] = eps.fac[:, 0], eps.goal
    out["most typical human path"] = cat["typical"] + sway
    out["re-drawn human"] = cat["drawn"] + sway + ses.cfg.noise_std * rng.standard_normal(
        sway.shape)
    for k in ("most typical human path", "re-drawn human"):
        out[k][:, 0] = eps.fac[:, 0]
    out["best single shift"] = nearest_single_shift(out["posterior mean"], eps)
    out["var"], out["ess"] = cat["var"], cat["ess"]
    return out


def nearest_single_shift(mean, eps: Episodes):
    """`[E, 50, 2]` per episode the one minimum-jerk shift start → goal (the simulator's
    duration for its amplitude, in whole frames; onset any frame that lands by frame 49) nearest
    `mean [E, 50, 2]`: the best a policy making one shift gets when the mean is the posterior's
    (a fixed path's expected squared error is its distance to the mean plus the variance)."""
    x0, goal = eps.fac[:, 0], eps.goal
    dur = np.ceil(primitives.ShiftTiming().frames(np.linalg.norm(goal - x0, axis=-1), eps.fps))
    onsets = np.arange(EPISODE_LENGTH)[:, None]                                  # [O, 1]
    tau = (np.arange(EPISODE_LENGTH)[None, None] - onsets[None]) / dur[:, None, None]
    paths = x0[:, None, None] + (goal - x0)[:, None, None] * simulator.min_jerk(tau)[..., None]
    late = onsets[None, :, 0] + dur[:, None] > EPISODE_LENGTH - 1                 # [E, O]
    dist = np.where(late, np.inf, np.sum((paths - mean[:, None]) ** 2, (2, 3)))
    dist[:, 0] = np.sum((paths[:, 0] - mean) ** 2, (1, 2))    # onset 0 always lands
    return paths[np.arange(len(x0)), np.argmin(dist, 1)]


def calibration(paths: dict, eps: Episodes) -> float:
    """The human's squared distance from the posterior mean over the posterior's own variance,
    frames 1..48 (1 when the posterior is right, above it by the Monte Carlo error)."""
    d = (eps.fac - paths["posterior mean"])[:, 1:-1]
    return float(np.sum(d ** 2) / np.sum(paths["var"][:, 1:-1]))


ROWS = ("posterior mean", "posterior mean, half A", "posterior mean, half B",
        "most typical human path", "best single shift", "re-drawn human", "ramp", "min_jerk",
        "human")
COLUMNS = ("asm", "r2_pitch", "r2_yaw", "sparc_pitch", "sparc_yaw", "shifts_per_episode",
           "dwell_median_s", "dwell_w1_s", "shift_amp_w1_rad", "timing_mae_frames",
           "timing_constant_mae_frames")


def session_rows(name, ft, fold, ses, eps, rng, m) -> list[dict]:
    """One row per `ROWS` entry for one held-out session (`evaluation.score` and context)."""
    paths = ceiling_paths(ses, eps, rng, m)
    scored = {k: evaluation.score(paths[k], eps) for k in ROWS[:6]}
    scored.update(evaluation.baseline_rows(eps, ("ramp", "min_jerk")))
    scored["human"] = evaluation.score(eps.fac, eps)
    extra = {"calibration": calibration(paths, eps), "ess_median": float(np.median(paths["ess"])),
             "ess_p05": float(np.percentile(paths["ess"], 5)), "num_samples": m}
    return [{"fold": fold, "session": name, "facilitator_type": ft, "row": row,
             "episodes": len(eps), **{c: scored[row][c] for c in COLUMNS}, **extra}
            for row in ROWS]


def averaged(rows: list[dict]) -> dict:
    """`{row: {column: mean over facilitator types of the mean over folds}}` (as the tables'
    averages), rows in their order, plus each posterior mean's R² extrapolated to infinitely
    many samples (`r2_*_limit`, from its halves A and B: the Monte Carlo error falls as 1 / M)."""
    out = {}
    for row in dict.fromkeys(r["row"] for r in rows):
        per_type = {}
        for r in rows:
            if r["row"] == row:
                per_type.setdefault(r["facilitator_type"], []).append(r)
        keys = [k for k, v in per_type[next(iter(per_type))][0].items()
                if isinstance(v, float)]
        out[row] = {c: float(np.mean([np.mean([r[c] for r in rs]) for rs in per_type.values()]))
                    for c in keys}
    for row in out:
        if f"{row}, half A" in out:
            for axis in ("r2_pitch", "r2_yaw"):
                halves = (out[f"{row}, half A"][axis] + out[f"{row}, half B"][axis]) / 2
                out[row][f"{axis}_limit"] = 2 * out[row][axis] - halves
    return out


def _timing(v: dict) -> str:
    x = v.get("timing_mae_frames")
    return "–" if x is None or not np.isfinite(x) else f"{x:.1f}"


def table(avg: dict) -> str:
    """The markdown table of `averaged`'s rows (the human-likeness columns where scored)."""
    full = "asm" in next(iter(avg.values()))
    head = ("| path | ASM | R² pitch / yaw | SPARC pitch / yaw | shifts / episode | dwell median "
            "(s) | dwell W1 (s) | shift amp. W1 (rad) | timing MAE (frames) |\n"
            "|---|---|---|---|---|---|---|---|---|"
            if full else "| path | R² pitch / yaw (frames 0, 4, …, 48, 49, weighted) | R² pitch / yaw "
            "(every frame) | SPARC pitch / yaw | shifts / episode | dwell median (s) | dwell W1 "
            "(s) | shift amp. W1 (rad) | timing MAE (frames) |\n|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for row, v in avg.items():
        line = f"| {row} | "
        if full:
            line += f"{v['asm']:.2f} | "
        line += f"{v['r2_pitch']:.3f} / {v['r2_yaw']:.3f} |"
        if not full and "r2_pitch_every_frame" in v:
            e = {k[:-len("_every_frame")]: x for k, x in v.items() if k.endswith("_every_frame")}
            line += (f" {e['r2_pitch']:.3f} / {e['r2_yaw']:.3f} | {e['sparc_pitch']:.2f} / "
                     f"{e['sparc_yaw']:.2f} | {e['shifts_per_episode']:.2f} | "
                     f"{e['dwell_median_s']:.2f} | {e['dwell_w1_s']:.2f} | "
                     f"{e['shift_amp_w1_rad']:.2f} | {_timing(e)} |")
        elif not full:
            line += " – | – | – | – | – | – | – |"
        if full:
            line += (f" {v['sparc_pitch']:.2f} / {v['sparc_yaw']:.2f} | "
                     f"{v['shifts_per_episode']:.2f} | {v['dwell_median_s']:.2f} | "
                     f"{v['dwell_w1_s']:.2f} | {v['shift_amp_w1_rad']:.2f} | {_timing(v)} |")
        lines.append(line)
    for row, v in avg.items():
        if "r2_pitch_limit" in v:
            lines.append(f"\n{row}, extrapolated to infinitely many samples: R² "
                         f"{v['r2_pitch_limit']:.3f} / {v['r2_yaw_limit']:.3f}.")
    constant = [x.get("timing_constant_mae_frames", x.get(
        "timing_constant_mae_frames_every_frame")) for x in avg.values()]
    constant = [c for c in constant if c is not None]
    if constant:
        lines.append(f"\nTiming MAE: the frames by which the half-way crossing of start → goal "
                     f"misses the human's; a crossing on the human's median frame misses by "
                     f"{constant[0]:.1f}.")
    v = next(iter(avg.values()))
    lines.append(f"\nCalibration (the human's squared distance from the first row / its "
                 f"posterior variance, frames 1-48): {v['calibration']:.3f}; effective samples "
                 f"per episode: median {v['ess_median']:.0f}, 5th percentile {v['ess_p05']:.0f}.")
    return "\n".join(lines) + "\n"


CAUSAL_FRAMES = tuple(range(4, 49, 4))   # the frames the causal posterior is computed on


def causal_paths(ses: Session, eps: Episodes, rng, m: int, batch: int = 8) -> dict:
    """`{name: [E, F, 2]}` on frames `(0, *CAUSAL_FRAMES, 49)` (rad, sway added): the causal
    posterior mean from each of two independent halves of `m` samples and from both (frame 0
    the recorded start, 49 the goal), with `"var"` (half A's) and `"ess"`, `"usable"` `[E, F]`."""
    start = np.asarray(eps.start)
    prev = eps.fac[:, 0] - eps.vel[:, 0] / eps.fps
    frames = (0, *CAUSAL_FRAMES, EPISODE_LENGTH - 1)
    halves = np.zeros((2, len(eps), len(frames), 2))
    var = np.zeros((len(eps), len(frames), 2))
    ess = np.zeros((len(eps), len(frames)))
    usable = np.zeros((len(eps), len(frames)))
    for j, k in enumerate(CAUSAL_FRAMES, start=1):
        for lo in range(0, len(eps), batch):
            sl = slice(lo, lo + batch)
            for h in range(2):
                post = causal_posterior(ses, start[sl], prev[sl], eps.fac[sl, 0],
                                        eps.goal[sl], k, rng, m)
                halves[h, sl, j] = post.mean[:, 0]
                if h == 0:
                    var[sl, j], ess[sl, j], usable[sl, j] = post.var[:, 0], post.ess, post.usable
    sway = ses.draws.sway[start[:, None] + np.asarray(frames)]
    halves += sway
    halves[:, :, 0], halves[:, :, -1] = eps.fac[:, 0], eps.goal
    return {"causal posterior mean, half A": halves[0], "causal posterior mean, half B":
            halves[1], "causal posterior mean": halves.mean(0), "var": var, "ess": ess,
            "usable": usable}


# Each computed frame stands for the frames up to the next (frames 0 and 49: themselves), so
# the R² on them estimates the R² on every frame (checked on the other rows).
FRAME_WEIGHTS = np.array([1.0, *[4.0] * len(CAUSAL_FRAMES), 1.0])


def open_loop_paths(ses: Session, eps: Episodes, rng, m: int, batch: int = 4,
                    past_turns: str = "known") -> dict:
    """`{name: [E, 50, 2]}` (rad, sway added; draws with the estimator's noise) of the causal
    posterior given what is known on frame 0 (`causal_posterior` with k = 0): its mean (frames
    0 and 49 the recorded start and goal), most typical and one drawn path — a plan made on
    frame 0 and never revised — the typical path moved `HEDGES` of the way to the mean, and
    the typical path or the mean per episode (`GATES`; the share given the mean under
    `gated(r) + SHARE`), and `MICRO_ROWS` with micro-motion (`+ MICRO`).
    `past_turns="drawn"`: only the speaker on frame 0 known, as in an episode's observation
    (the names get `OBSERVATION_ONLY` appended)."""
    start = np.asarray(eps.start)
    prev = eps.fac[:, 0] - eps.vel[:, 0] / eps.fps
    parts = {"mean": [], "typical": [], "drawn": []}
    for lo in range(0, len(eps), batch):
        sl = slice(lo, lo + batch)
        post = causal_posterior(ses, start[sl], prev[sl], eps.fac[sl, 0], eps.goal[sl], 0, rng,
                                m, predict=range(EPISODE_LENGTH), past_turns=past_turns)
        for key in parts:
            parts[key].append(getattr(post, key))
    sway = ses.draws.sway[start[:, None] + np.arange(EPISODE_LENGTH)]
    out = {f"open-loop {name}": np.concatenate(parts[key]) + sway for key, name in
           (("mean", "posterior mean"), ("typical", "most typical human path"),
            ("drawn", "re-drawn human"))}
    out["open-loop re-drawn human"] += ses.cfg.noise_std * rng.standard_normal(sway.shape)
    for key in out:
        out[key][:, 0] = eps.fac[:, 0]
    out["open-loop posterior mean"][:, -1] = eps.goal
    typical, mean = out["open-loop most typical human path"], out["open-loop posterior mean"]
    for alpha in HEDGES:
        out[hedged(alpha)] = typical + alpha * (mean - typical)
    for radius in GATES:
        out[gated(radius)], out[gated(radius) + SHARE] = gate(typical, mean, radius)
    noise = rng.spawn(1)[0]          # its own stream: every other row's draws stay as they were
    for name in MICRO_ROWS:
        out[name + MICRO] = out[name] + ses.cfg.noise_std * noise.standard_normal(sway.shape)
        out[name + MICRO][:, 0] = eps.fac[:, 0]
    if past_turns == "drawn":
        out = {k + OBSERVATION_ONLY: v for k, v in out.items()}
    return out


OBSERVATION_ONLY = ", turns before frame 0 drawn"

# How far the open-loop typical path is moved toward the posterior mean: (1 - a) typical + a mean.
# Squared error is convex in the path, so its R² is at least (1 - a) R²(typical) + a R²(mean);
# the rows say what the hedge costs in human-likeness (shift count, amplitudes, SPARC).
HEDGES = (0.2, 0.35, 0.5)


def hedged(alpha: float) -> str:
    """The row name of the open-loop typical path moved `alpha` of the way to the mean."""
    return f"open-loop typical path, {alpha:.2f} of the way to the mean"


# An episode's choice between the two, made on frame 0 from the posterior alone: the mean where
# the typical path lies farther than r (RMS over the frames and both axes, rad) from it — where
# the cues leave the timing open — and the typical path elsewhere.
GATES = (0.05, 0.075, 0.085, 0.1)
SHARE = ", share of episodes"   # key suffix: the fraction of episodes given the mean


def gate(typical, mean, radius: float):
    """`(path [E, 50, 2], share)`: per episode `mean` where it lies farther than `radius` (rad,
    RMS over frames and axes) from `typical`, else `typical`; `share` the fraction given the
    mean."""
    unsure = np.sqrt(np.mean((typical - mean) ** 2, axis=(1, 2))) > radius
    return np.where(unsure[:, None, None], mean, typical), float(np.mean(unsure))


def gated(radius: float) -> str:
    """The row name of the typical path, replaced by the mean where they lie `radius` apart."""
    return f"open-loop typical path, the mean where they differ by > {radius:.3f} rad"


# The rows again with the estimator's noise per frame and axis (`SimConfig.noise_std`, 0.003
# rad, as the recorded human and the re-drawn one carry, and as a policy's `micro_motion`): a
# conditional-mean path has none, which SPARC sees.
MICRO = ", with micro-motion"
MICRO_ROWS = ("open-loop most typical human path", hedged(0.35), *map(gated, GATES))


CAUSAL_ROWS = ("causal posterior mean", "causal posterior mean, half A",
               "causal posterior mean, half B", "open-loop posterior mean",
               "open-loop most typical human path", *map(hedged, HEDGES), *map(gated, GATES),
               *(name + MICRO for name in MICRO_ROWS),
               "open-loop re-drawn human",
               "open-loop posterior mean" + OBSERVATION_ONLY,
               "open-loop most typical human path" + OBSERVATION_ONLY, "posterior mean",
               "most typical human path", "best single shift", "re-drawn human", "ramp",
               "min_jerk", "human")


def causal_session_rows(name, ft, fold, ses, eps, rng, m) -> list[dict]:
    """R² pitch / yaw on frames `(0, *CAUSAL_FRAMES, 49)` (`FRAME_WEIGHTS`: an estimate of the
    R² on every frame) of every `CAUSAL_ROWS` entry for one session — the privileged
    posterior's rows from `ceiling_paths` on the same episodes, with their R² on every frame
    (`r2_*_every_frame`) beside; the last row the recorded human, scored as the paths are."""
    frames = np.asarray((0, *CAUSAL_FRAMES, EPISODE_LENGTH - 1))
    paths = causal_paths(ses, eps, rng, m)
    full = ceiling_paths(ses, eps, rng, m)
    full.update(open_loop_paths(ses, eps, rng, m))
    full.update(open_loop_paths(ses, eps, rng, m, past_turns="drawn"))
    full.update(evaluation.baseline_paths(eps, ("ramp", "min_jerk")))
    full["human"] = eps.fac              # the targets' reference: its SPARC, shifts and dwells
    true = eps.fac[:, frames]
    cal = float(np.sum((true - paths["causal posterior mean"])[:, 1:-1] ** 2)
                / np.sum(paths["var"][:, 1:-1]))
    out = []
    for row in CAUSAL_ROWS:
        pred = paths[row] if row.startswith("causal") else full[row][:, frames]
        every = {} if row.startswith("causal") else {
            f"{k}_every_frame": v for k, v in evaluation.score(full[row], eps).items()
            if k in COLUMNS}
        out.append({"fold": fold, "session": name, "facilitator_type": ft, "row": row,
                    "episodes": len(eps), "frames": frames.tolist(),
                    **evaluation.r2_on_frames(pred, true, FRAME_WEIGHTS), **every,
                    **({"share_given_the_mean": full[row + SHARE]} if row + SHARE in full
                       else {}),
                    "calibration": cal,
                    "ess_median": float(np.median(paths["ess"][:, 1:-1])),
                    "ess_p05": float(np.percentile(paths["ess"][:, 1:-1], 5)),
                    "usable_median": float(np.median(paths["usable"][:, 1:-1])),
                    "num_samples": m})
    return out


def define_flags() -> None:
    flags.DEFINE_integer("num_samples", 2048, "Monte Carlo samples per episode in each half")
    flags.DEFINE_integer("max_episodes", 0, "episodes per session (evenly spaced); 0 = all")
    flags.DEFINE_bool("causal", False, "the causal posterior (what a policy can know) on frames "
                      "0, 4, ..., 48, 49 beside the privileged one, instead of the privileged "
                      "one on every frame")
    flags.DEFINE_integer("seed", 0, "Monte Carlo seed")
    flags.DEFINE_string("out", None, "directory for rows.jsonl and table.md (default: "
                        "experiments/results/gaze_study_motion/bayes_ceiling[_causal])")


def check_settings(num_samples, max_episodes) -> None:
    """`UserError` naming the first bad flag: `num_samples` an integer >= 2 (two halves are
    compared), `max_episodes` an integer >= 0."""
    for name, value, least in (("num_samples", num_samples, 2), ("max_episodes", max_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise UserError(f"--{name} must be an integer >= {least}, got {value!r}")


def main(argv):
    del argv
    f = flags.FLAGS
    check_settings(f.num_samples, f.max_episodes)
    out = check_writable(f.out or ("experiments/results/gaze_study_motion/bayes_ceiling"
                                   + ("_causal" if f.causal else "")), "--out")
    rng = np.random.default_rng(f.seed)
    make_rows = causal_session_rows if f.causal else session_rows
    rows = []
    for fold in FOLDS:
        for name, ft, ses, eps in held_out(fold):
            if f.max_episodes:
                eps = eps.take(np.unique(np.linspace(0, len(eps) - 1,
                                                     f.max_episodes).astype(int)))
            new = make_rows(name, ft, fold, ses, eps, rng, f.num_samples)
            rows += new
            print(f"fold {fold} {name}: {len(eps)} episodes, {new[0]['row']} R² "
                  f"{new[0]['r2_pitch']:.3f} / {new[0]['r2_yaw']:.3f}, calibration "
                  f"{new[0]['calibration']:.3f}", flush=True)
    text = table(averaged(rows))
    atomic_jsonl(os.path.join(out, "rows.jsonl"), rows)
    atomic_write(os.path.join(out, "table.md"), lambda f: f.write(text))
    print(text)


if __name__ == "__main__":
    define_flags()
    cli.run(main)
