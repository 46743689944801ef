"""The gaze runs, as functions the absl scripts call: corpus → TFDS shards (one split per
facilitator label × fold × train / test) → for each design, agent and cell: train (or reuse
the checkpoints) → closed-loop evaluation on the held-out sessions (`ibc_jax.tasks.gaze.
evaluation`) → rows for the report (`experiments.gaze.report`).

Run directories. An agent's checkpoints live in `<runs_dir>/<agent>-<hash>/<label>_fold<f>/`,
the hash that of its *training record* (`train_record`: the agent's operative config without
its inference section, the data settings, the corpus' fingerprint, what the design trains,
the run format): designs that train the same thing share checkpoints, whatever they change in
inference or execution. Each evaluation writes `evals/<hash of its eval record>/` inside
(`eval.json`, `rollouts.npz`, its record). A directory of an older run format is refused.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import os
import time

import jax
import numpy as np

from data_prep.gaze.splits import split_name
from experiments.configs import gaze_designs
from experiments.gaze.settings import TaskSettings
from ibc_jax import configs
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json, atomic_write, undefined_to_null
from ibc_jax.normalizers import fit_normalization
from ibc_jax.tasks.gaze import evaluation, onset
from ibc_jax.tasks.gaze.design import GazeDesign, training_data
from ibc_jax.tasks.gaze.env import GazeParams
from ibc_jax.tasks.gaze.episodes import Episodes
from ibc_jax.training import check_data, data_mesh, train

RERUN_HINT = "delete the run directory to retrain it"


def corpus_fingerprint(corpus_dir: str) -> str:
    """Short hash of the corpus' table names, sizes and sidecars: shards and runs of another
    corpus (e.g. one rebuilt with another seed or length) are never reused."""
    h = hashlib.sha1()
    for path in sorted(glob.glob(os.path.join(corpus_dir, "*.csv"))):
        h.update(os.path.basename(path).encode())
        h.update(str(os.path.getsize(path)).encode())
        meta = path[:-4] + ".meta.json"
        if os.path.exists(meta):
            with open(meta, "rb") as f:
                h.update(f.read())
    return h.hexdigest()[:8]


def own_tables(corpus_dir: str) -> list[str]:
    """The gaze tables in `corpus_dir` that are not default-corpus sessions (e.g. tables from
    your own recordings): when there is one, the default corpus is neither built nor completed
    there, so simulated sessions never mix into a corpus of recordings."""
    from data_prep.gaze.simulator import CORPUS

    default = {name for name, _, _ in CORPUS}
    names = (os.path.basename(p)[:-4] for p in glob.glob(os.path.join(corpus_dir, "*.csv")))
    return sorted(n for n in names if n not in default)


def record_hash(record: dict) -> str:
    return hashlib.sha1(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()[:8]


def train_record(agent_config, settings: TaskSettings, design: GazeDesign,
                 devices: int = 1) -> dict:
    """What a run directory is keyed by and records: the agent's operative config without the
    inference keys (`configs.training_sections`), the data settings, the corpus' fingerprint,
    what the design trains, and the number of devices training is data-parallel over (the
    batch's gradient is summed in another order, so the checkpoints differ in the last bits)."""
    record = configs.training_sections(agent_config)
    record["data"] = {**settings.data_record(), "corpus": corpus_fingerprint(settings.corpus_dir),
                      "design": design.training_record()}
    if settings.extra_corpus_seeds:  # only then: the runs of the corpus alone keep their keys
        record["data"]["extra_corpora"] = {
            str(seed): corpus_fingerprint(settings.extra_corpus_dir(seed))
            for seed in settings.extra_corpus_seeds}
    record["devices"] = devices
    return record


def eval_record(agent_config, settings: TaskSettings, design: GazeDesign) -> dict:
    """What an evaluation directory is keyed by: the inference keys of the agent's config,
    how the design's plans are executed, and the evaluation sample."""
    return {"format": configs.RUN_FORMAT,
            "inference": configs.inference_sections(agent_config),
            "execution": design.execution_record(),
            "eval": {"episodes": settings.eval_episodes, "seed": settings.eval_seed},
            # The crossing-frame energy is trained at evaluation (seconds): its schedule.
            **({"onset": {"steps": onset.STEPS, "batch": onset.BATCH, "width": onset.WIDTH,
                          "learning_rate": onset.LEARNING_RATE,
                          "weight_decay": onset.WEIGHT_DECAY}}
               if design.onset_threshold else {})}


def fit_onset(design: GazeDesign, train_eps: Episodes, seed: int):
    """`(model, row fields)`: the crossing-frame energy (`onset.fit` on the training episodes,
    keyed by the training seed) that `design.onset_threshold` times the first shift with;
    `(None, {})` for a design without."""
    if not design.onset_threshold:
        return None, {}
    t0 = time.time()
    model, losses = onset.fit(*onset.training_pairs(design, train_eps), jax.random.key(seed))
    return model, {"onset_final_loss": float(losses[-200:].mean()),
                   "onset_train_s": round(time.time() - t0, 1)}


def shard_config(settings: TaskSettings):
    """The `ShardConfig` of the settings, named after its scheme (with k for kfold), stride,
    gap, folds, episode rule and the corpus' fingerprint: shards of other settings never share
    a directory."""
    from data_prep.gaze.tfds import ShardConfig

    s = settings
    scheme = s.scheme + (str(s.k) if s.scheme == "kfold" else "")
    name = f"{scheme}_s{s.stride}_g{s.max_gap}" + (
        "" if s.folds == (0, 1) else "_f" + "".join(map(str, s.folds))) + (
        "" if s.require_participants else "_lenient") + f"_c{corpus_fingerprint(s.corpus_dir)}"
    return ShardConfig(name=name, scheme=s.scheme, k=s.k, stride=s.stride, max_gap=s.max_gap,
                       folds=s.folds, require_participants=s.require_participants)


def write_shards(settings: TaskSettings):
    """Builds the corpus' shards (no-op if present); returns the TFDS builder."""
    from data_prep.gaze.tfds import build

    corpus = settings.corpus_dir
    if not glob.glob(os.path.join(corpus, "*.csv")):
        raise UserError(f"task.corpus_dir {corpus!r}: no gaze tables (*.csv) there "
                        f"({'missing directory' if not os.path.isdir(corpus) else 'empty'}); "
                        "build one with `python -m experiments.gaze.build_corpus` or `make run`")
    return build(settings.data_dir, corpus, shard_config(settings))


def extra_builders(settings: TaskSettings) -> dict:
    """`{seed: TFDS builder}` of `task.extra_corpus_seeds`: each seed's simulated corpus
    (`build_corpus`, a no-op once complete) and its shards (fold 0 of the scheme, whose
    training and held-out sessions are together every session of each label), built unless
    present. {} without extra seeds. Refused for a corpus of your own tables: simulated
    sessions are never mixed into recordings."""
    from data_prep.gaze.simulator import build_corpus

    if not settings.extra_corpus_seeds:
        return {}
    own = own_tables(settings.corpus_dir)
    if own:
        raise UserError(f"task.extra_corpus_seeds={list(settings.extra_corpus_seeds)} adds "
                        f"simulated sessions, but task.corpus_dir {settings.corpus_dir!r} holds "
                        f"tables of your own ({', '.join(own[:3])}{', …' if len(own) > 3 else ''}"
                        "); leave task.extra_corpus_seeds empty for recordings")
    out = {}
    for seed in settings.extra_corpus_seeds:
        extra = dataclasses.replace(settings, corpus_dir=settings.extra_corpus_dir(seed),
                                    folds=(0,), extra_corpus_seeds=())
        build_corpus(extra.corpus_dir, settings.num_frames, seed=seed)
        out[seed] = write_shards(extra)
    return out


def extra_episodes(builders: dict, label: str) -> list[Episodes]:
    """Every episode of facilitator `label` in each extra corpus of `builders`
    (`extra_builders`), its sessions named `<session>@seed<s>` (the extra corpora reuse the
    default corpus' session names)."""
    from data_prep.gaze.tfds import cells

    out = []
    for seed, builder in builders.items():
        if (label, 0) not in cells(builder):
            raise UserError(f"task.extra_corpus_seeds: the corpus of seed {seed} has no "
                            f"sessions of label {label!r} (it has {sorted({c[0] for c in cells(builder)})})")
        for eps in load_fold(builder, label, 0):
            eps.session = np.char.add(eps.session.astype(str), f"@seed{seed}")
            out.append(eps)
    return out


def load_fold(builder, label: str, fold: int) -> tuple[Episodes, Episodes]:
    from data_prep.gaze.tfds import load_split

    return (load_split(builder, split_name(label, fold, "train")),
            load_split(builder, split_name(label, fold, "test")))


def eval_subset(eps: Episodes, n: int, seed: int) -> Episodes:
    """At most `n` episodes, drawn without replacement (seeded), in recording order."""
    if len(eps) <= n:
        return eps
    idx = np.sort(np.random.default_rng(seed).choice(len(eps), n, replace=False))
    return eps.take(idx)


def prepare_training(agent_config, train_eps: Episodes, design: GazeDesign):
    """Training pairs of `design` (shuffled, seeded), env params (action bounds from the
    data's env-unit actions, the data's frame rate, the design's action kind, cues and servo),
    agent and its initial state. The agent's action bounds are the per-dimension range of its
    (encoded) actions."""
    data, env_actions = training_data(design, train_eps)
    perm = np.random.default_rng(agent_config.train.seed).permutation(len(data["action"]))
    data = {k: v[perm] for k, v in data.items()}
    params = GazeParams.create(train_eps, env_actions, action_kind=design.env_kind,
                               servo_omega=float(design.servo_omega),
                               time_to_go=design.time_to_go, speaking=design.speaking,
                               speech_age=design.speech_age, feedback=design.feedback,
                               start_velocity=design.start_velocity, faces=design.faces)
    agent = configs.make_agent(agent_config, data["observation"].shape[1], design.act_dim)
    norm = fit_normalization(data["observation"], data["action"], data["action"].min(0),
                             data["action"].max(0), agent.action_norm)
    state = agent.init(jax.random.key(agent_config.train.seed), norm,
                       num_examples=len(data["action"]))
    return data, params, agent, state


def _training_seconds(workdir: str, add: float, trained_steps: int) -> float:
    """Seconds spent training the checkpoints of `workdir` (summed over the runs that trained
    steps there; a run that only restored adds nothing)."""
    path = os.path.join(workdir, "training_seconds.json")
    total = 0.0
    if os.path.exists(path):
        with open(path) as f:
            total = float(json.load(f)["seconds"])
    if trained_steps > 0:
        total += add
        atomic_json(path, {"seconds": round(total, 1)})
    return total


def json_row(row: dict) -> dict:
    """`row` for strict JSON: undefined metrics (NaN) become null, listed under
    `null_metrics`."""
    out, names = undefined_to_null(row)
    if names:
        out["null_metrics"] = {"names": names, "note": "undefined for these episodes (NaN)"}
    return out


def train_eval(agent_config, settings: TaskSettings, builder, label: str, fold: int,
               design_name: str, progress: bool = True, corpus: str = "simulated") -> dict:
    """Trains (or reuses) one agent under one design on one (label, fold) and evaluates it on
    the held-out sessions; returns the evaluation row (also written to its eval directory)."""
    design = gaze_designs.get(design_name)
    agent_name = agent_config.agent
    config = gaze_designs.apply(agent_config, design.overrides(agent_name))
    configs.check_config(config)
    mesh = data_mesh() if jax.device_count() > 1 else None
    devices = mesh.size if mesh is not None else 1
    record = train_record(config, settings, design.gaze, devices)
    cell = f"{label}_fold{fold}"
    workdir = os.path.join(settings.runs_dir, f"{agent_name}-{record_hash(record)}", cell)
    configs.check_rerun(workdir, record, RERUN_HINT)
    train_eps, test_eps = load_fold(builder, label, fold)
    extra = extra_episodes(extra_builders(settings), label)
    if extra:
        train_eps = Episodes.concatenate([train_eps, *extra])
    data, params, agent, state = prepare_training(config, train_eps, design.gaze)
    train_cfg = configs.make_train_config(config)
    check_data(data, train_cfg)
    os.makedirs(workdir, exist_ok=True)
    configs.write_operative_config(workdir, record, RERUN_HINT)
    start_step = _checkpointed_step(workdir)
    t0 = time.time()
    state, history = train(agent, state, data, train_cfg, workdir=workdir, progress=progress,
                           mesh=mesh)
    trained = int(state.step) - start_step
    train_s = _training_seconds(workdir, time.time() - t0, trained)
    erecord = eval_record(config, settings, design.gaze)
    eval_dir = os.path.join(workdir, "evals", record_hash(erecord))
    os.makedirs(eval_dir, exist_ok=True)
    atomic_json(os.path.join(eval_dir, "eval_record.json"), erecord, sort_keys=True)
    n = settings.eval_episodes
    sel = test_eps if n == 0 else eval_subset(test_eps, n, settings.eval_seed)
    onset_model, onset_fields = fit_onset(design.gaze, train_eps, train_cfg.seed)
    t0 = time.time()
    row, pred = evaluation.evaluate_agent(agent, state, params, sel, settings.eval_seed,
                                          design.gaze, onset_model)
    row.update(onset_fields)
    row.update({
        "design": design_name, "design_description": design.gaze.describe(),
        "agent": agent_name, "facilitator_type": label, "fold": fold, "corpus": corpus,
        "train_sessions": sorted(set(train_eps.session)),
        "extra_corpus_seeds": list(settings.extra_corpus_seeds),
        "test_sessions": sorted(set(test_eps.session)),
        "test_episodes": int(len(test_eps)),
        "train_pairs": int(len(data["action"])), "train_steps": int(state.step),
        "train_s": round(train_s, 1), "trained_now": trained > 0,
        "eval_s": round(time.time() - t0, 1),
        "final_loss": history[-1].get("train/loss") if history else None,
        "workdir": eval_dir, "checkpoints": workdir,
    })
    atomic_json(os.path.join(eval_dir, "eval.json"), json_row(row), default=float,
                allow_nan=False)
    atomic_write(os.path.join(eval_dir, "rollouts.npz"), lambda f: np.savez(
        f, pred=pred, true=sel.fac, goal=sel.goal, session=sel.session.astype(str),
        start=sel.start, fps=sel.fps), binary=True)
    return row


def baseline_rows(settings: TaskSettings, builder, label: str, fold: int,
                  corpus: str = "simulated") -> list[dict]:
    """The scripted baselines' rows on the same evaluation episodes as the agents'."""
    _, test_eps = load_fold(builder, label, fold)
    n = settings.eval_episodes
    sel = test_eps if n == 0 else eval_subset(test_eps, n, settings.eval_seed)
    return [{**scores, "design": "scripted", "agent": name, "facilitator_type": label,
             "fold": fold, "corpus": corpus, "test_episodes": int(len(test_eps)),
             "test_sessions": sorted(set(test_eps.session))}
            for name, scores in evaluation.baseline_rows(sel).items()]


def _checkpointed_step(workdir: str) -> int:
    """The newest checkpoint step in `workdir` (0 if none): what a run there resumes from."""
    path = os.path.join(workdir, "checkpoints")
    steps = [int(n) for n in os.listdir(path) if n.isdigit()] if os.path.isdir(path) else []
    return max(steps, default=0)
