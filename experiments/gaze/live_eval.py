"""The live facilitator end to end (`make live-facilitator`): for every facilitator type and
fold, train the selectors (the *when* model; IBC and MSE *where*) on the training sessions, run
them live over each held-out session from its first frame to its last — beside the rule
baselines — and compare with the human; export the IBC facilitator of every cell; replay one
held-out session through the stream interface; write the session table, a timeline and a
rendered clip. The rows and the table: `experiments.gaze.live_report`.

    python -m experiments.gaze.live_eval --config=experiments/configs/gaze_live.py:run

Outputs in `task.results_dir`: `sessions.md` / `sessions.csv` / `rows.jsonl` (one row per
session, policy and seed; the table averages over sessions, folds and seeds per type, then
over types), `timeline.png` (one held-out minute: who speaks, whom the human looks at, whom
each policy looks at), `clip.gif` (the same minute from above: seats, speech, the human's and
the robot's gaze rays), `live_replay.json` (the stream interface on that session: its
commands against the whole-session scan's). Checkpoints in `task.runs_dir/<agent>-<hash>/`,
exports in `task.runs_dir/export/<type>_fold<f>/` (`python -m experiments.gaze.live`).
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import io
import json
import os
import time

import jax
import numpy as np
from absl import flags

from data_prep.gaze.simulator import build_corpus
from data_prep.gaze.splits import make_splits
from data_prep.gaze.table import read_meta, read_table
from data_prep.gaze.windows import session_stream
from experiments.gaze.live_report import markdown, session_rows, to_csv
from experiments.gaze.pipeline import own_tables
from ibc_jax import cli, configs
from ibc_jax.agents.ensemble import ensemble_of, stack_states
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_directory, atomic_json, atomic_jsonl, atomic_write, undefined_to_null
from ibc_jax.normalizers import fit_normalization
from ibc_jax.tasks.gaze import live, rules, selectors, teacher
from ibc_jax.tasks.gaze import session_metrics as sm
from ibc_jax.tasks.gaze.facilitator_export import export
from ibc_jax.tasks.gaze.primitives import fit_shift_timing
from ibc_jax.training import train

RESULT_FILES = ("sessions.md", "sessions.csv", "rows.jsonl", "timeline.png", "clip.gif",
                "live_replay.json")


def load_streams(corpus_dir: str) -> dict:
    """`{session: (SessionStream, table)}` of every gaze table in `corpus_dir`."""
    out = {}
    for path in sorted(glob.glob(os.path.join(corpus_dir, "*.csv"))):
        table = read_table(path)
        out[table.name] = (session_stream(table), table)
    if not out:
        raise UserError(f"task.corpus_dir {corpus_dir!r}: no gaze tables (*.csv)")
    return out


def live_config(section, train_streams) -> live.LiveConfig:
    """The tick's settings (`config.live`), at the corpus' frame rate, with the shift timing
    fitted to the training sessions' own shifts."""
    fps = {s.fps for s in train_streams}
    if len(fps) != 1:
        raise UserError(f"the training sessions mix frame rates {sorted(fps)}")
    fps = fps.pop()
    timing = fit_shift_timing([s.fac for s in train_streams], fps)
    return live.LiveConfig(fps=fps, timing=timing, **dict(section))


def training_pairs(cfg: live.LiveConfig, streams, stride: int, model: str = "where") -> dict:
    """`{"observation": [N, 51], "action": [N, act_dim]}`: the teacher-forced features of
    every `stride`-th usable frame and its label — `teacher.training_targets` (`model="where"`)
    or, for the *when* model of `target = "hazard"`, `teacher.shift_starts` (`[N, 1]`)."""
    obs, act = [], []
    for s in streams:
        labels, usable = (teacher.shift_starts(s) if model == "when"
                          else teacher.training_targets(cfg, s))
        ok = usable[::stride]
        feat, lab = teacher.teacher_features(cfg, s)[::stride][ok], labels[::stride][ok]
        if model == "where":
            feat, lab = live.where_pairs(cfg, feat, lab)
        obs.append(feat)
        act.append(lab)
    return {"observation": np.concatenate(obs).astype(np.float32),
            "action": np.concatenate(act).astype(np.float32)}


def _hash(record) -> str:
    return hashlib.sha1(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()[:8]


def train_selector(agent_config, cfg: live.LiveConfig, train_streams, stride: int, seed: int,
                   runs_dir: str, cell: str, progress: bool = True, model: str = "where"):
    """Trains (or resumes) one selector's agent — its *where* model (`cfg.target`'s labels)
    or, `model="when"`, the hazard's *when* model; returns `(agent, state, workdir, record,
    seconds)`. The *where* frames of `target = "hazard"` are sparse (`where_frames` per
    shift) and all taken (stride 1)."""
    config = agent_config.copy_and_resolve_references()
    config.train.seed = seed
    if model == "where" and cfg.target == "hazard":
        stride = 1
    record = configs.training_sections(config)
    record["data"] = {"sessions": sorted(s.name for s in train_streams), "stride": stride,
                      "fps": cfg.fps, "target": "shift_starts" if model == "when" else cfg.target,
                      "lookahead_frames": cfg.lookahead_frames,
                      "onset_scale_s": cfg.onset_scale_s, "clip_s": cfg.clip_s,
                      "frames": [s.num_frames for s in train_streams],
                      "features": [list(f) for f in live.LIVE_LAYOUT.fields]}
    if model == "where" and cfg.target == "hazard":
        record["data"]["where_frames"] = cfg.where_frames
    if model == "where" and cfg.where_frame != "world":   # earlier run directories keep names
        record["data"]["where_frame"] = cfg.where_frame
    workdir = os.path.join(runs_dir, f"{config.agent}-{_hash(record)}", cell)
    configs.check_rerun(workdir, record, "delete the run directory to retrain it")
    data = training_pairs(cfg, train_streams, stride, model)
    perm = np.random.default_rng(seed).permutation(len(data["action"]))
    data = {k: v[perm] for k, v in data.items()}
    agent = configs.make_agent(config, live.LIVE_LAYOUT.dim, data["action"].shape[1])
    act = data["action"]
    norm = fit_normalization(data["observation"], act, act.min(0), act.max(0), agent.action_norm)
    os.makedirs(workdir, exist_ok=True)
    configs.write_operative_config(workdir, record, "delete the run directory to retrain it")
    t0 = time.time()
    state, _ = train(agent, agent.init(jax.random.key(seed), norm), data,
                     configs.make_train_config(config), workdir=workdir, progress=progress)
    return agent, state, workdir, configs.operative(config), time.time() - t0


def member_seeds(seed: int, members: int) -> list[int]:
    """The training seeds of the `members` *where* models of training seed `seed`: seed 0's
    are 0 … K − 1, seed 1's K … 2K − 1 (independent of every other seed's)."""
    return [seed * members + i for i in range(members)]


def train_where(agent_config, cfg: live.LiveConfig, train_streams, stride: int, seed: int,
                members: int, runs_dir: str, cell: str, progress: bool = True):
    """The *where* agent of training seed `seed`: one trained agent (`members` = 1) or the
    ensemble of `members` trained with `member_seeds` (`agents.ensemble`: the mean energy /
    prediction, their stacked state); `(agent, state, workdir(s), record, seconds)`."""
    if members < 1:
        raise UserError(f"task.where_members must be >= 1, got {members}")
    trained = [train_selector(agent_config, cfg, train_streams, stride, s, runs_dir,
                              f"{cell}_seed{s}", progress)
               for s in member_seeds(seed, members)]
    agent, state, workdir, operative, _ = trained[0]
    seconds = sum(x[4] for x in trained)
    if members == 1:
        return agent, state, workdir, operative, seconds
    return (ensemble_of(agent), stack_states([x[1] for x in trained]),
            [x[2] for x in trained], operative, seconds)


def evaluate(cfg, selector_fn, selector_state, streams, seed: int) -> dict:
    """`{session: trajectory dict}` of one selector live over each of `streams`."""
    runner = live.session_runner(cfg, selector_fn)
    return {s.name: runner(selector_state, s, jax.random.key(seed)) for s in streams}


def calibrate_hazard(cfg: live.LiveConfig, agent, when_agent, states, train_streams,
                     seed: int, frames: int, rounds: int = 2) -> live.LiveConfig:
    """`cfg` with the `hazard_gain` under which the facilitator, run live over the first
    `frames` frames of each training session, makes as many shifts per minute as the human
    did there (`rounds` fixed-point steps gain ← gain · human / robot, from 1): the *when*
    model is calibrated on the human's frames, and the robot's own gaze shifts what it sees.
    With `cfg.rate_tau_s` > 0 also the `launch_rate` (launches per fixating tick) that the
    last step aims at — the last run's, times the same ratio — which the rate control then
    holds on line. The runs here have a fixed gain."""
    streams = [s.window(0, min(frames, s.num_frames)) for s in train_streams]
    human = np.mean([sm.session_figures(s.fac, s, s.fac_valid.astype(bool))["shifts_per_min"]
                     for s in streams])
    fixed = dataclasses.replace(cfg, rate_tau_s=0.0)
    for _ in range(rounds):
        runs = evaluate(fixed, selectors.learned_selector(agent, when_agent, fixed), states,
                        streams, seed)
        robot = np.mean([sm.session_figures(runs[s.name]["pos"], s,
                                            s.fac_valid.astype(bool))["shifts_per_min"]
                         for s in streams])
        ratio = human / max(robot, 1e-6)
        launched = sum(int(r["launched"].sum()) for r in runs.values())
        asked = sum(int((~r["shifting"]).sum() + r["launched"].sum()) for r in runs.values())
        fixed = dataclasses.replace(fixed, hazard_gain=float(
            np.clip(fixed.hazard_gain * ratio, *selectors.GAIN_RANGE)))
    rate = min(launched / max(asked, 1) * ratio, 0.5) if cfg.rate_tau_s > 0 else 0.0
    return dataclasses.replace(cfg, hazard_gain=fixed.hazard_gain, launch_rate=float(rate))


def run(config, progress: bool = True) -> dict:
    t_start = time.time()
    t = config.task
    if not own_tables(t.corpus_dir):
        build_corpus(t.corpus_dir, t.num_frames)
    cli.stage(f"sessions: {t.corpus_dir}")
    data = load_streams(t.corpus_dir)
    sessions = [(n, int(read_meta(os.path.join(t.corpus_dir, f"{n}.csv"))["num_people"]),
                 table.facilitator_type) for n, (_, table) in data.items()]
    splits = make_splits(sessions, t.scheme, k=t.k)
    wanted = {x.strip() for x in t.labels.split(",") if x.strip()}
    cells = [(label, fold) for label, fold in sorted(splits)
             if fold in t.folds and (not wanted or label in wanted)]
    cli.note(f"{len(data)} sessions; cells {cells}")
    rows, clip_runs = [], {}
    for label, fold in cells:
        train_names, test_names = splits[(label, fold)]
        train_s = [data[n][0] for n in train_names]
        test_s = [data[n][0] for n in test_names]
        cfg = live_config(config.live, train_s)
        params = rules.fit_rule_params(train_s, cfg.lookahead_frames)
        cell = f"{label}_fold{fold}"
        cli.stage(f"{cell}: train {train_names}, test {test_names}")
        for rule in rules.RULES:
            runs = evaluate(cfg, rules.rule_selector(rule), params, test_s, 0)
            rows += session_rows(label, fold, 0, rule, runs, test_s)
            clip_runs.setdefault(rule, {}).update(runs)
        for seed in t.seeds:
            hazard = cfg.target == "hazard"
            when_agent = when_state = when_operative = None
            if hazard:
                when_agent, when_state, _, when_operative, secs = train_selector(
                    config.when, cfg, train_s, t.train_stride, seed, t.runs_dir,
                    f"{cell}_seed{seed}", progress, model="when")
                cli.note(f"when (hazard) seed {seed}: train {secs:.0f} s")
            for agent_name in ("ibc", "mse"):
                agent, state, workdir, operative, secs = train_where(
                    config[agent_name], cfg, train_s, t.train_stride, seed, t.where_members,
                    t.runs_dir, cell, progress)
                agent_cfg, states = cfg, state
                if hazard:
                    states = {"where": state, "when": when_state}
                    t0 = time.time()
                    agent_cfg = calibrate_hazard(cfg, agent, when_agent, states, train_s, seed,
                                                 t.calibrate_frames)
                    cli.note(f"{agent_name} seed {seed}: hazard gain "
                             f"{agent_cfg.hazard_gain:.3f}, launch rate "
                             f"{agent_cfg.launch_rate:.4f} ({time.time() - t0:.0f} s)")
                selector_fn = selectors.learned_selector(agent, when_agent, agent_cfg)
                runs = evaluate(agent_cfg, selector_fn, states, test_s, seed)
                new = session_rows(label, fold, seed, agent_name, runs, test_s)
                for r in new:
                    r["hazard_gain"] = agent_cfg.hazard_gain if hazard else None
                    r["launch_rate"] = agent_cfg.launch_rate if hazard else None
                rows += new
                if seed == t.seeds[0]:
                    clip_runs.setdefault(agent_name, {}).update(runs)
                fig = {k: np.nanmean([r[k] for r in new]) for k in ("speaker_gaze",
                                                                     "shifts_per_min")}
                cli.note(f"{agent_name} seed {seed}: looks at speaker "
                         f"{fig['speaker_gaze']:.2f}, shifts/min {fig['shifts_per_min']:.1f} "
                         f"(train {secs:.0f} s)")
                if agent_name == "ibc" and seed == t.seeds[0]:
                    export(os.path.join(t.runs_dir, "export", cell), operative, state,
                           agent_cfg, label=label, trained_on=train_names,
                           record={"workdir": workdir},
                           when=(when_operative, when_state) if hazard else None,
                           members=t.where_members)
    cli.stage("report")
    md = markdown(rows)
    clip = t.clip_session if t.clip_session in data else next(iter(data))
    replay = replay_check(config, data, clip, cells, splits)
    with atomic_directory(t.results_dir, expect=RESULT_FILES) as tmp:
        atomic_write(os.path.join(tmp, "sessions.md"), lambda f: f.write(md))
        atomic_write(os.path.join(tmp, "sessions.csv"), lambda f: f.write(to_csv(rows)))
        atomic_jsonl(os.path.join(tmp, "rows.jsonl"), [undefined_to_null(r)[0] for r in rows])
        atomic_json(os.path.join(tmp, "live_replay.json"), replay)
        if all(clip in runs for runs in clip_runs.values()):
            from experiments.gaze import live_plots

            stream, table = data[clip]
            live_plots.timeline(stream, {p: r[clip] for p, r in clip_runs.items()},
                                os.path.join(tmp, "timeline.png"), t.clip_start_s,
                                t.clip_seconds)
            live_plots.clip_gif(stream, table, clip_runs["ibc"][clip],
                                os.path.join(tmp, "clip.gif"), t.clip_start_s,
                                t.clip_seconds)
    print()
    print(md)
    print(f"live replay of {clip}: {replay['summary']}")
    total = time.time() - t_start
    print(f"results: {t.results_dir}/ (sessions.md, timeline.png, clip.gif); exports: "
          f"{t.runs_dir}/export/<type>_fold<f>/; total {total:.0f} s")
    return {"rows": rows, "total_s": total, "replay": replay}


def replay_check(config, data, clip: str, cells, splits) -> dict:
    """`clip`'s table through the stream interface (JSON lines → `experiments.gaze.live`)
    with the export of the cell that holds it out; its commands against the whole-session
    scan of the same facilitator on the same observations (agreeing to float precision until
    float noise tips one of the stochastic selector's draws)."""
    from data_prep.gaze.replay import observation_lines
    from ibc_jax.tasks.gaze.facilitator import Facilitator
    from ibc_jax.tasks.gaze.facilitator_stream import replay_observations, stream_commands

    t = config.task
    cell = next(((label, fold) for label, fold in cells if clip in splits[(label, fold)][1]),
                None)
    if cell is None:
        return {"summary": f"{clip} is held out by no cell run here"}
    path = os.path.join(t.runs_dir, "export", f"{cell[0]}_fold{cell[1]}")
    fac = Facilitator.load(path, seed=t.seeds[0])
    stream, table = data[clip]
    lines = list(observation_lines(table, t.clip_start_s, t.clip_seconds))
    out = io.StringIO()
    t0 = time.time()
    code = stream_commands(fac, lines, out, err=io.StringIO())
    seconds = time.time() - t0
    commands = [json.loads(line) for line in out.getvalue().splitlines()]
    first = int(round(t.clip_start_s * stream.fps))
    window = stream.window(first, first + len(commands))
    head, obs = replay_observations(Facilitator.load(path, seed=t.seeds[0]), lines)
    scan = live.session_runner(fac.cfg, fac.selector_fn)(
        fac.selector_state, window, jax.random.key(t.seeds[0]), start=head, obs=obs)
    got = np.array([[c["yaw"], c["pitch"]] for c in commands])
    gap = float(np.abs(got[:-1] - scan["pos"][1:]).max())
    return {"session": clip, "export": path, "lines": len(lines), "exit_code": code,
            "seconds": round(seconds, 2), "max_gap_rad": gap,
            "summary": f"{len(commands)} commands in {seconds:.1f} s, exit code {code}, "
                       f"largest gap to the scan {gap:.2g} rad"}


def define_flags() -> None:
    cli.define_config_file("config", "experiments/configs/gaze_live.py:run",
                           "Live facilitator config (task, tick, selector agents).")


def main(_):
    cli.quiet_libraries()
    run(flags.FLAGS.config)


if __name__ == "__main__":
    define_flags()
    cli.run(main)

