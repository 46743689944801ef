"""The gaze task end to end, as functions the absl scripts call.

corpus (gaze tables) → TFDS shards (one split per facilitator type × fold × train/test) →
in-memory training pairs → `ibc_jax.training.train` → closed-loop rollouts in the gaze env on
held-out sessions → ASM / R² / SPARC → tables and plots (`experiments.gaze.tables`).

Two configs meet here: an agent config (`experiments/configs/gaze_{ibc,mse}.py`: the agent and
its schedule) and the gaze config (`experiments/configs/gaze.py`: corpus, shards, splits,
evaluation, directories), shared by every agent of a run; a design
(`experiments/configs/gaze_designs.py`: action representation, cues, agent overrides) says how
the policy's action and observation are represented.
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

from data_prep.gaze.simulator import look_at_angles
from data_prep.gaze.splits import SCHEMES, scheme_folds
from data_prep.gaze.table import FACILITATOR_TYPES, read_meta
from experiments.configs import gaze_designs
from experiments.gaze.tables import json_row
from ibc_jax import configs
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json, atomic_write
from ibc_jax.normalizers import fit_normalization
from ibc_jax.tasks.gaze import design as gaze_design
from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.env import GazeParams, make_rollouts
from ibc_jax.tasks.gaze.episodes import MAX_PARTICIPANTS, Episodes
from ibc_jax.training import check_data, data_mesh, train

# Run directories are named by the hash of their record (`run_record`), so another config never
# lands in one; if the recorded config differs anyway (a hand-edited file), it is not reused.
RERUN_HINT = "delete the run directory to retrain it"
# The gaze settings that shape an agent's training data (and so belong to its run directory).
DATA_KEYS = ("scheme", "k", "stride", "max_gap")
# Design fields newer than recorded runs, left out of a record at their default (those runs keep
# their directories).
DESIGN_LATER_DEFAULTS = {"servo_omega": 300.0, "servo_lead": 0}


def require_participants(gaze_config) -> bool:
    """The gaze config's episode rule (`require_participants`; True, the paper's, when a config
    predates the field)."""
    return bool(gaze_config.get("require_participants", True))


def check_configs(agent_config, gaze_config) -> None:
    """`UserError` naming the first bad field of an agent config (agent, schedule) or of the
    gaze config (scheme, folds, types, episode rule, evaluation)."""
    configs.check_config(agent_config)
    g = gaze_config
    if g.scheme not in SCHEMES:
        raise UserError(f"gaze_config.scheme must be one of {SCHEMES}, got {g.scheme!r}")
    folds = scheme_folds(g.scheme, g.k)
    if not g.folds or set(g.folds) - set(folds):
        raise UserError(f"gaze_config.folds must be among {folds} ({g.scheme}), got {g.folds}")
    if not g.types or set(g.types) - set(FACILITATOR_TYPES):
        raise UserError(f"gaze_config.types must be among {FACILITATOR_TYPES}, got {g.types}")
    if not isinstance(g.get("require_participants", True), bool):
        raise UserError("gaze_config.require_participants must be True or False, got "
                        f"{g.require_participants!r}")
    if g.eval_episodes < 1:
        raise UserError(f"gaze_config.eval_episodes must be >= 1, got {g.eval_episodes}")
    gaze_designs.names(g.designs)


def corpus_fingerprint(corpus_dir: str) -> str:
    """Short hash of the corpus' table names, sizes and sidecars: shards of another corpus
    (e.g. one rebuilt with another seed) are never reused."""
    h = hashlib.sha1()
    for path in sorted(glob.glob(os.path.join(corpus_dir, "*.csv"))):
        h.update(os.path.basename(path).encode())
        h.update(str(os.path.getsize(path)).encode())
        meta = path[:-4] + ".meta.json"
        if os.path.exists(meta):
            with open(meta, "rb") as f:
                h.update(f.read())
    return h.hexdigest()[:8]


def run_record(agent_config, gaze_config, design: gaze_design.GazeDesign = gaze_design.PAPER,
               devices: int = 1) -> dict:
    """What a run directory is keyed by and records (`operative_config.json`): the sections the
    agent reads (`configs.operative`: an MSE run ignores every IBC section; with the design's
    overrides applied) and the gaze settings that shape its training data — shards, the
    corpus' fingerprint, the episode rule when lenient (absent under the paper's rule, so
    those runs keep their directories) and the design (action representation, chunks, cues) —
    and, when training is data-parallel over `devices` > 1, their number (the batch's gradient
    is summed in another order, so the checkpoints differ in the last bits and diverge from
    there; absent on one device, so those runs keep their directories)."""
    record = configs.operative(agent_config)
    if devices > 1:
        record["devices"] = devices
    record["data"] = {k: gaze_config[k] for k in DATA_KEYS}
    if not require_participants(gaze_config):
        record["data"]["require_participants"] = False
    record["data"]["corpus"] = corpus_fingerprint(gaze_config.corpus_dir)
    record["data"]["design"] = {k: v for k, v in dataclasses.asdict(design).items()
                                if DESIGN_LATER_DEFAULTS.get(k, object()) != v}
    return record


def run_tag(record: dict) -> str:
    """`<schedule>-<hash of the record>`: runs of different records never share a workdir."""
    text = json.dumps(record, sort_keys=True, default=str)
    return f"{record.get('schedule', 'run')}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"


def shard_config(gaze_config):
    """The `ShardConfig` of the gaze config, named after its scheme (with k for kfold), stride,
    gap, folds, episode rule (`_lenient` when `require_participants` is False; nothing under
    the paper's rule, so existing shards keep their directory) and the corpus' fingerprint:
    shards of other settings never share a directory."""
    from data_prep.gaze.tfds import ShardConfig

    g = gaze_config
    strict = require_participants(g)
    scheme = g.scheme + (str(g.k) if g.scheme == "kfold" else "")
    name = f"{scheme}_s{g.stride}_g{g.max_gap}" + (
        "" if tuple(g.folds) == (0, 1) else "_f" + "".join(map(str, g.folds))) + (
        "" if strict else "_lenient") + f"_c{corpus_fingerprint(g.corpus_dir)}"
    return ShardConfig(name=name, scheme=g.scheme, k=g.k, stride=g.stride, max_gap=g.max_gap,
                       folds=tuple(g.folds), require_participants=strict)


def write_shards(gaze_config):
    """Builds the corpus' shards (no-op if present); returns the TFDS builder."""
    from data_prep.gaze.tfds import build

    corpus = gaze_config.corpus_dir
    if not glob.glob(os.path.join(corpus, "*.csv")):
        raise UserError(f"gaze_config.corpus_dir {corpus!r}: no gaze tables (*.csv) there "
                        f"({'missing directory' if not os.path.isdir(corpus) else 'empty'}); "
                        "build one with `python -m experiments.gaze.build_corpus` or `make run`")
    return build(gaze_config.data_dir, corpus, shard_config(gaze_config))


def load_fold(builder, facilitator_type: str, fold: int) -> tuple[Episodes, Episodes]:
    from data_prep.gaze.splits import split_name
    from data_prep.gaze.tfds import load_split

    return (load_split(builder, split_name(facilitator_type, fold, "train")),
            load_split(builder, split_name(facilitator_type, fold, "test")))


def eval_subset(eps: Episodes, n: int, seed: int) -> Episodes:
    """At most `n` episodes, drawn without replacement (seeded), in recording order."""
    if len(eps) <= n:
        return eps
    idx = np.sort(np.random.default_rng(seed).choice(len(eps), n, replace=False))
    return eps.take(idx)


def prepare_training(agent_config, gaze_config, train_eps: Episodes,
                     design: gaze_design.GazeDesign = gaze_design.PAPER):
    """Training pairs of `design` (shuffled, seeded), env params (action bounds from the
    data's env-unit actions, the data's frame rate, the design's action kind and cues), agent,
    state. The agent's action bounds are the per-dimension range of its (encoded) actions."""
    del gaze_config
    data, env_actions = gaze_design.training_data(design, train_eps)
    perm = np.random.default_rng(agent_config.train.seed).permutation(len(data["action"]))
    data = {k: v[perm] for k, v in data.items()}
    params = GazeParams.create(train_eps, env_actions, action_kind=design.env_kind,
                               **design.servo_gains,
                               time_to_go=design.time_to_go, speaking=design.speaking,
                               feedback=design.feedback)
    agent = configs.make_agent(agent_config, data["observation"].shape[1], design.act_dim)
    norm = fit_normalization(data["observation"], data["action"], data["action"].min(0),
                             data["action"].max(0), agent.action_norm)
    state = agent.init(jax.random.key(agent_config.train.seed), norm,
                       num_examples=len(data["action"]))
    return data, params, agent, state


def participant_faces(corpus_dir: str, eps: Episodes) -> np.ndarray:
    """`[E, 5, 2]`: the (yaw, pitch) at which each episode's facilitator looks at each
    participant's face (seat order, zero-padded), from its session's seat azimuths (sidecar),
    faces at one height on a circle around the camera (the radius cancels)."""
    out = np.zeros((len(eps), MAX_PARTICIPANTS, 2))
    for name in sorted(set(eps.session)):
        meta = read_meta(os.path.join(corpus_dir, f"{name}.csv"))
        angles = look_at_angles(np.asarray(meta["seat_azimuths_rad"], float))
        f = int(meta["facilitator_person"])
        parts = [p for p in range(int(meta["num_people"])) if p != f]
        out[eps.session == name, :len(parts)] = angles[f, parts]
    return out


def evaluate_policy(agent, state, params: GazeParams, eps: Episodes, seed: int,
                    design: gaze_design.GazeDesign = gaze_design.PAPER, faces=None):
    """Closed-loop rollouts of `agent` under `design` on `eps` (at their frame rate, which must
    be the training data's: `params.fps`); returns `(metrics, predicted [E, 50, 2])`. The
    metrics: the paper's (ASM, R², SPARC), SPARC over the joined profiles, and the
    human-likeness figures (`metrics.human_likeness`; the speaker-gaze fraction needs `faces`
    [E, 5, 2] and episodes with speech activity)."""
    params = params.with_episodes(eps).replace(**design.servo_gains)
    rollouts = make_rollouts(lambda s: gaze_design.design_policy(design, agent, s))
    pred, _ = rollouts(state, params, jax.random.key(seed))
    pred = np.asarray(pred)
    out = metrics.evaluate(pred, eps.fac, eps.goal, eps.fps)
    speaking = None if eps.speaking is None else eps.speaking[:, :, 1:]
    out.update(metrics.human_likeness(pred, eps.fac, eps.fps, faces, eps.mask, speaking))
    # Context: a policy that never moves (its ASM = episodes whose goal is the start already).
    hold = metrics.evaluate(np.repeat(eps.fac[:, :1], eps.fac.shape[1], axis=1), eps.fac,
                            eps.goal, eps.fps)
    out.update({"hold_asm": hold["asm"], "hold_asm_reached": hold["asm_reached"],
                "hold_r2_pitch": hold["r2_pitch"],
                "hold_r2_yaw": hold["r2_yaw"],
                "goal_distance": float(np.mean(np.linalg.norm(eps.goal - eps.fac[:, 0], axis=-1))),
                "fps": eps.fps})
    return out, pred


def train_eval(agent_config, gaze_config, builder, facilitator_type: str, fold: int,
               progress: bool = True, design: str = "paper") -> dict:
    """Trains one agent under one design (a name of `experiments/configs/gaze_designs.py`,
    whose agent overrides are applied to `agent_config`) on one (type, fold) and evaluates it
    on the held-out sessions.

    Writes `<runs_dir>/<tag>/<design>/<agent>/<type>_fold<f>/` (checkpoints, metrics.jsonl,
    eval.json, rollouts.npz with the predicted and recorded trajectories, goals and fps);
    returns the evaluation row. An inference variant (`checkpoints_of`) trains (or resumes) in
    its source design's directory and writes only its evaluation (eval.json, rollouts.npz, its
    operative config naming the checkpoints) in its own.
    """
    g = gaze_config
    entry = gaze_designs.get(design)
    source = gaze_designs.get(entry["checkpoints_of"] or design)
    agent_name = agent_config.agent
    cell = f"{facilitator_type}_fold{fold}"
    train_config = gaze_designs.apply(agent_config, source[agent_name])
    eval_config = gaze_designs.apply(agent_config, entry[agent_name])
    check_configs(train_config, g)
    check_configs(eval_config, g)
    mesh = data_mesh() if jax.device_count() > 1 else None
    record = run_record(train_config, g, source["design"],
                        devices=mesh.size if mesh is not None else 1)
    workdir = os.path.join(g.runs_dir, run_tag(record), source["name"], agent_name, cell)
    configs.check_rerun(workdir, record, RERUN_HINT)
    eval_dir = workdir
    if entry["checkpoints_of"]:
        eval_record = {**run_record(eval_config, g, entry["design"]), "checkpoints": workdir}
        eval_dir = os.path.join(g.runs_dir, run_tag(eval_record), design, agent_name, cell)
    train_eps, test_eps = load_fold(builder, facilitator_type, fold)
    data, params, agent, state = prepare_training(train_config, g, train_eps, source["design"])
    train_cfg = configs.make_train_config(train_config)
    check_data(data, train_cfg)
    os.makedirs(workdir, exist_ok=True)
    configs.write_operative_config(workdir, record, RERUN_HINT)
    t0 = time.time()
    state, history = train(agent, state, data, train_cfg, workdir=workdir, progress=progress,
                           mesh=mesh)
    train_s = time.time() - t0
    if eval_dir != workdir:
        agent = configs.make_agent(eval_config, agent.obs_dim, agent.act_dim)
        os.makedirs(eval_dir, exist_ok=True)
        configs.write_operative_config(eval_dir, eval_record, RERUN_HINT)
    sel = eval_subset(test_eps, g.eval_episodes, g.eval_seed)
    t0 = time.time()
    row, pred = evaluate_policy(agent, state, params, sel, g.eval_seed, entry["design"],
                                participant_faces(g.corpus_dir, sel))
    row.update({
        "design": design, "design_label": entry["design"].name(),
        "agent": agent_name, "facilitator_type": facilitator_type, "fold": fold,
        "train_sessions": sorted(set(train_eps.session)),
        "test_sessions": sorted(set(test_eps.session)),
        "train_pairs": int(len(data["action"])), "train_steps": int(state.step),
        "train_s": round(train_s, 1), "eval_s": round(time.time() - t0, 1),
        "final_loss": history[-1].get("train/loss") if history else None,
        "workdir": eval_dir, "checkpoints": workdir,
    })
    atomic_json(os.path.join(eval_dir, "eval.json"), json_row(row), default=float, allow_nan=False)
    atomic_write(os.path.join(eval_dir, "rollouts.npz"), lambda f: np.savez(
        f, pred=pred, true=sel.fac, goal=sel.goal, session=sel.session.astype(str),
        start=sel.start, fps=sel.fps), binary=True)
    return row
