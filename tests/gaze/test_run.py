"""End to end on a tiny corpus: corpus → shards → IBC + MSE → report and plots (slow: jit), and
what run directories are keyed by (`experiments.gaze.pipeline`, `.settings`, `.run`)."""

import copy
import dataclasses
import json
import os

import numpy as np
import pytest

from experiments.configs import gaze, gaze_designs
from experiments.gaze import pipeline
from experiments.gaze.run import run
from experiments.gaze.settings import TaskSettings
from ibc_jax.errors import UserError
from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.design import GazeDesign
from ibc_jax.tasks.gaze.env import GazeParams, replay


def tiny_config(tmp_path):
    c = gaze.get_config("run")
    t = c.task
    t.corpus_dir = str(tmp_path / "corpus")
    t.data_dir = str(tmp_path / "tfds")
    t.runs_dir = str(tmp_path / "runs")
    t.results_dir = str(tmp_path / "results")
    t.num_frames = 450
    t.eval_episodes = 4
    t.labels = "teacher"
    for agent in ("ibc", "mse"):
        a = c[agent]
        a.train.num_steps = 20
        a.train.log_every = 10
        a.train.checkpoint_every = 10
        if agent == "ibc":
            a.langevin.num_iterations = 2
            a.inference.num_action_samples = 16  # the default design averages 16
    return c


@pytest.mark.slow
def test_run_end_to_end(tmp_path):
    c = tiny_config(tmp_path)
    out = run(c, progress=False)
    agents = [r for r in out["rows"] if r["design"] != "scripted"]
    assert [(r["design"], r["agent"], r["facilitator_type"], r["fold"]) for r in agents] == [
        ("paper", "ibc", "teacher", 0), ("paper", "mse", "teacher", 0),
        ("decisive", "ibc", "teacher", 0), ("decisive", "mse", "teacher", 0)]
    scripted = [r for r in out["rows"] if r["design"] == "scripted"]
    assert [r["agent"] for r in scripted] == ["hold", "ramp", "min_jerk"]
    md = (tmp_path / "results" / "tables.md").read_text()
    for r in agents:
        assert r["train_steps"] == 20 and r["num_episodes"] == 4 and r["fps"] == 30.0
        assert r["trained_now"] and r["train_s"] > 0
        assert not set(r["train_sessions"]) & set(r["test_sessions"])
        # The reported metrics are the ones of the saved rollouts, recomputed.
        ro = np.load(os.path.join(r["workdir"], "rollouts.npz"))
        assert ro["pred"].shape == ro["true"].shape == (4, 50, 2) and float(ro["fps"]) == 30.0
        np.testing.assert_array_equal(ro["pred"][:, 0], ro["true"][:, 0])  # same start
        again = metrics.evaluate(ro["pred"], ro["true"], ro["goal"], float(ro["fps"]))
        for k in ("asm", "asm_reached", "r2_pitch", "r2_yaw", "sparc_pitch", "sparc_yaw",
                  "sparc_yaw_human", "final_distance", "sparc_joined_yaw"):
            assert r[k] == pytest.approx(again[k], nan_ok=True), k
        # eval.json and the tables carry the same numbers.
        saved = json.load(open(os.path.join(r["workdir"], "eval.json")))
        assert saved["asm"] == r["asm"] and saved["r2_yaw"] == pytest.approx(r["r2_yaw"])
        assert r["workdir"].startswith(os.path.join(r["checkpoints"], "evals"))
        assert 0 <= r["speaker_gaze_human"] <= 1 and r["shifts_per_episode_human"] > 0
    hold = scripted[0]
    ro = np.load(os.path.join(agents[0]["workdir"], "rollouts.npz"))
    assert hold["asm"] == metrics.asm(ro["true"][:, 0], ro["goal"])
    ibc_row, mse_row, ibc_d, mse_d = agents
    assert (f"| Teacher | {ibc_row['asm']:.2f} | {mse_row['asm']:.2f} | {ibc_d['asm']:.2f} | "
            f"{mse_d['asm']:.2f} | 0.96 | 0.92 | 4 | {hold['asm']:.2f} |" in md)
    assert (f"| Teacher | {ibc_row['r2_pitch']:.2f} / {ibc_row['r2_yaw']:.2f} | "
            f"{mse_row['r2_pitch']:.2f} / {mse_row['r2_yaw']:.2f} | "
            f"{ibc_d['r2_pitch']:.2f} / {ibc_d['r2_yaw']:.2f} |" in md)
    assert f"| IBC decisive | {ibc_d['asm']:.2f} |" in md and "| min-jerk |" in md
    res = tmp_path / "results"
    assert os.path.getsize(res / "trajectories_teacher_fold0.png") > 1000
    assert (res / "tables.csv").read_text().startswith("table,design,facilitator_type")
    rows = [json.loads(line) for line in open(res / "rows.jsonl")]
    assert [row["asm"] for row in rows] == [r["asm"] for r in out["rows"]]
    # The replayed ground truth of the evaluation episodes scores ASM 1 and R² ≈ 1.
    settings = TaskSettings.from_config(c.task)
    builder = pipeline.write_shards(settings)
    _, test_eps = pipeline.load_fold(builder, "teacher", 0)
    sel = pipeline.eval_subset(test_eps, settings.eval_episodes, settings.eval_seed)
    np.testing.assert_array_equal(sel.fac, np.load(os.path.join(mse_row["workdir"],
                                                                "rollouts.npz"))["true"])
    truth = np.asarray(replay(GazeParams.create(sel, sel.actions), sel.actions))
    replayed = metrics.evaluate(truth, sel.fac, sel.goal, sel.fps)
    assert replayed["asm"] == 1.0 and min(replayed["r2_pitch"], replayed["r2_yaw"]) > 0.999
    # A second run reuses the checkpoints (no training: the training seconds stay those of
    # the first run) and reports the same numbers.
    again = run(c, progress=False)
    for a, b in zip(again["rows"], out["rows"], strict=True):
        assert a.get("workdir") == b.get("workdir") and a["asm"] == b["asm"]
        assert a["sparc_yaw"] == pytest.approx(b["sparc_yaw"], nan_ok=True)
        if "trained_now" in a:
            assert not a["trained_now"] and a["train_s"] == b["train_s"]


def _train_hash(config, settings, design=None, devices=1):
    design = GazeDesign() if design is None else design
    return pipeline.record_hash(pipeline.train_record(config, settings, design, devices))


def test_run_directories_are_keyed_by_what_the_agent_trains(tmp_path):
    """An IBC-only edit, an inference setting, how plans are executed, an evaluation setting or
    an output directory leave a run directory where it is; the agent's training sections, the
    data settings, what the design trains and the device count move it."""
    c = tiny_config(tmp_path)
    s = TaskSettings.from_config(c.task)
    mse, ibc = c.mse, c.ibc
    base = _train_hash(mse, s)
    assert "langevin" not in pipeline.train_record(mse, s, GazeDesign())
    for key, value in (("eval_episodes", 7), ("results_dir", "elsewhere"), ("labels", ""),
                       ("designs", "paper")):
        t = copy.deepcopy(c.task)
        t[key] = value
        assert _train_hash(mse, TaskSettings.from_config(t)) == base, key
    for key, value in (("stride", 10), ("max_gap", 3), ("extra_corpus_seeds", (1,))):
        t = copy.deepcopy(c.task)
        t[key] = value
        assert _train_hash(mse, TaskSettings.from_config(t)) != base, key
    for design in (GazeDesign(time_to_go=True), GazeDesign(action="setpoint"),
                   GazeDesign(horizon=4, execute=2)):
        assert _train_hash(mse, s, design) != base, design
    chunks = GazeDesign(action="goal_offset", horizon=8, execute=4)
    assert _train_hash(mse, s, chunks) == _train_hash(
        mse, s, dataclasses.replace(chunks, execute=2, servo_omega=20.0, servo_lead=1))
    wider = copy.deepcopy(mse)
    wider.network.width = 64
    assert _train_hash(wider, s) != base
    ibc_base = _train_hash(ibc, s)
    sampled = gaze_designs.apply(ibc, {"inference.average": 16, "inference.coherence": 2.0,
                                       "langevin.again_num_iterations": 3})
    assert _train_hash(sampled, s) == ibc_base
    assert _train_hash(gaze_designs.apply(ibc, {"langevin.num_iterations": 3}), s) != ibc_base
    # Data-parallel training (several devices) gets its own directory.
    assert _train_hash(mse, s, devices=2) != base
    # The evaluation record moves with inference, execution and the evaluation sample.
    e = pipeline.eval_record(ibc, s, chunks)
    assert pipeline.eval_record(sampled, s, chunks) != e
    assert pipeline.eval_record(ibc, s, dataclasses.replace(chunks, servo_omega=20.0)) != e


def test_designs_that_differ_only_in_inference_share_checkpoints(tmp_path, monkeypatch):
    """Two designs that train the same thing (here: the paper's, and the paper's with plans
    averaged over 2 samples) train once: the second evaluates the same checkpoints and writes
    its evaluation to a directory of its own."""
    from data_prep.gaze.simulator import build_corpus

    monkeypatch.setitem(gaze_designs.INFERENCES, "mean2", {"inference.average": 2})
    monkeypatch.setitem(gaze_designs.DESIGNS, "paper_mean2", dataclasses.replace(
        gaze_designs.DESIGNS["paper"], inference="mean2"))
    c = tiny_config(tmp_path)
    s = TaskSettings.from_config(c.task)
    build_corpus(s.corpus_dir, s.num_frames)
    builder = pipeline.write_shards(s)
    src = pipeline.train_eval(c.ibc, s, builder, "teacher", 0, "paper", progress=False)
    var = pipeline.train_eval(c.ibc, s, builder, "teacher", 0, "paper_mean2", progress=False)
    assert var["checkpoints"] == src["checkpoints"] and var["workdir"] != src["workdir"]
    assert src["trained_now"] and not var["trained_now"] and var["train_steps"] == 20
    assert var["train_s"] == src["train_s"]
    record = json.load(open(os.path.join(var["workdir"], "eval_record.json")))
    assert record["inference"]["inference"]["average"] == 2
    src_pred = np.load(os.path.join(src["workdir"], "rollouts.npz"))["pred"]
    var_pred = np.load(os.path.join(var["workdir"], "rollouts.npz"))["pred"]
    assert not np.array_equal(src_pred, var_pred)  # the averaged plans differ
    assert json.load(open(os.path.join(src["workdir"], "eval.json")))["asm"] == src["asm"]


def test_a_design_timed_by_the_onset_energy_shares_the_agents_checkpoints(tmp_path):
    """`decisive_medoid_timed` is `decisive_medoid_mode` with the first shift timed by the
    crossing-frame energy: the same checkpoints, an evaluation of its own whose record holds
    the energy's schedule, its row the energy's training loss, and other rollouts."""
    from data_prep.gaze.simulator import build_corpus
    from ibc_jax.tasks.gaze import onset

    c = tiny_config(tmp_path)
    s = TaskSettings.from_config(c.task)
    build_corpus(s.corpus_dir, s.num_frames)
    builder = pipeline.write_shards(s)
    base = pipeline.train_eval(c.mse, s, builder, "teacher", 0, "decisive_medoid_mode",
                               progress=False)
    timed = pipeline.train_eval(c.mse, s, builder, "teacher", 0, "decisive_medoid_timed",
                                progress=False)
    assert timed["checkpoints"] == base["checkpoints"] and timed["workdir"] != base["workdir"]
    assert not timed["trained_now"] and "onset_final_loss" not in base
    # Below chance (ln 51 nats) once trained, above 0: what 1,000 steps fit of 4 sessions.
    assert 0.0 < timed["onset_final_loss"] < np.log(onset.NUM_CLASSES)
    record = json.load(open(os.path.join(timed["workdir"], "eval_record.json")))
    assert record["execution"]["onset_threshold"] == 0.5
    assert record["onset"]["steps"] == onset.STEPS
    assert "onset" not in json.load(open(os.path.join(base["workdir"], "eval_record.json")))
    pred = {r["design"]: np.load(os.path.join(r["workdir"], "rollouts.npz"))["pred"]
            for r in (base, timed)}
    assert not np.array_equal(pred["decisive_medoid_mode"], pred["decisive_medoid_timed"])
    assert timed["asm"] >= 0.75


def test_extra_corpora_add_training_sessions_and_keep_the_held_out_ones(tmp_path):
    """`task.extra_corpus_seeds`: each seed's simulated corpus is built beside the corpus (its
    own manifest seed), its sessions of the cell's label join the training episodes under
    names of their own, the held-out episodes and the scripted rows stay the corpus' own, and
    the checkpoints go to a directory of their own."""
    from data_prep.gaze.simulator import build_corpus

    c = tiny_config(tmp_path)
    s = TaskSettings.from_config(c.task)
    build_corpus(s.corpus_dir, s.num_frames)
    builder = pipeline.write_shards(s)
    base = pipeline.train_eval(c.mse, s, builder, "teacher", 0, "paper", progress=False)
    c.task.extra_corpus_seeds = (1, 2)
    extra = TaskSettings.from_config(c.task)
    row = pipeline.train_eval(c.mse, extra, builder, "teacher", 0, "paper", progress=False)
    for seed in (1, 2):
        manifest = json.load(open(os.path.join(f"{s.corpus_dir}_seed{seed}", "corpus.json")))
        assert manifest["seed"] == seed
    own = set(base["train_sessions"])
    added = set(row["train_sessions"]) - own
    assert own <= set(row["train_sessions"]) and added
    assert {name.rsplit("@", 1)[1] for name in added} == {"seed1", "seed2"}
    # Every teacher session of each extra corpus: fold 0's training and held-out ones.
    assert len(added) == 2 * len(own | set(base["test_sessions"]))
    assert row["train_pairs"] > 2 * base["train_pairs"]
    assert row["test_sessions"] == base["test_sessions"]
    assert row["test_episodes"] == base["test_episodes"]
    assert row["extra_corpus_seeds"] == [1, 2] and base["extra_corpus_seeds"] == []
    assert row["checkpoints"] != base["checkpoints"]
    base_ro = np.load(os.path.join(base["workdir"], "rollouts.npz"))
    ro = np.load(os.path.join(row["workdir"], "rollouts.npz"))
    np.testing.assert_array_equal(ro["true"], base_ro["true"])  # the same held-out episodes
    # The extra sessions are other conversations, not copies of the corpus' own.
    builders = pipeline.extra_builders(extra)
    eps = pipeline.extra_episodes(builders, "teacher")
    train_eps, test_eps = pipeline.load_fold(builder, "teacher", 0)
    assert len(eps) == 4 and not any(
        e.fac.shape == o.fac.shape and np.allclose(e.fac, o.fac)
        for e in eps for o in (train_eps, test_eps))


def test_extra_corpora_are_refused_for_your_own_tables(tmp_path):
    c = tiny_config(tmp_path)
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "lab_2024_teacher.csv").write_text("")
    c.task.extra_corpus_seeds = (1,)
    with pytest.raises(UserError, match=r"task.extra_corpus_seeds=\[1\] .*\(lab_2024_teacher\)"):
        pipeline.extra_builders(TaskSettings.from_config(c.task))
    assert not os.path.exists(f"{corpus}_seed1")


def test_a_run_directory_of_an_older_format_is_refused(tmp_path):
    """A run directory recorded by older code (no run format) is named, never reinterpreted."""
    from ibc_jax import configs

    c = tiny_config(tmp_path)
    s = TaskSettings.from_config(c.task)
    record = pipeline.train_record(c.mse, s, GazeDesign())
    workdir = tmp_path / "runs" / "old"
    (workdir / "checkpoints" / "20").mkdir(parents=True)
    old = {k: v for k, v in record.items() if k != "format"}
    (workdir / "operative_config.json").write_text(json.dumps(old))
    with pytest.raises(UserError, match="record format none .* this code writes format 2"):
        configs.check_rerun(str(workdir), record, "delete it")


DATA_PARALLEL_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
import jax
from experiments.gaze.run import run
from tests.gaze.test_run import tiny_config
import pathlib
assert jax.device_count() == 2, jax.devices()
c = tiny_config(pathlib.Path({tmp!r}))
c.task.designs = "paper"
for row in run(c, progress=False)["rows"]:
    if row["design"] != "scripted":
        print("WORKDIR", row["checkpoints"], row["train_steps"])
"""


@pytest.mark.slow
def test_training_is_data_parallel_on_two_devices(tmp_path):
    """With two devices a gaze cell trains data-parallel (batch split over them) into a
    directory of its own, keyed by the device count."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "JAX_NUM_CPU_DEVICES"}
    env.update(XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    script = DATA_PARALLEL_SCRIPT.format(root=ROOT, tmp=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    runs = [line.split()[1:] for line in r.stdout.splitlines() if line.startswith("WORKDIR")]
    assert len(runs) == 2  # IBC and MSE, paper protocol, teacher fold 0
    for workdir, steps in runs:
        assert int(steps) == 20
        record = json.load(open(os.path.join(workdir, "operative_config.json")))
        assert record["devices"] == 2


ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_cli_missing_corpus_is_one_line(tmp_path):
    import subprocess
    import sys

    corpus = str(tmp_path / "no_corpus")
    env = dict(os.environ, PYTHONPATH=ROOT, TF_CPP_MIN_LOG_LEVEL="2")
    cmd = [sys.executable, "-m", "experiments.gaze.train_eval",
           "--config=experiments/configs/gaze.py:run", f"--config.task.corpus_dir={corpus}",
           f"--config.task.data_dir={tmp_path / 'tfds'}", f"--config.task.runs_dir={tmp_path}"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: task.corpus_dir") and corpus in last, last


@pytest.mark.parametrize("key, value, message", [
    ("folds", (2,), r"task.folds must be among \(0, 1\)"),
    ("eval_episodes", -1, "task.eval_episodes must be an integer >= 0"),
    ("scheme", "loo", "task.scheme must be one of"),
    ("stride", 0, "task.stride must be an integer >= 1, got 0"),
    ("num_frames", -1, "task.num_frames must be an integer >= 50, got -1"),
    ("max_gap", -3, "task.max_gap must be an integer >= 0, got -3"),
    ("require_participants", "no", "task.require_participants must be True or False, got 'no'"),
    ("designs", "paper,nope", "unknown design 'nope'"),
    ("labels", 3, "task.labels must be a comma-separated string"),
    ("extra_corpus_seeds", (0,), "task.extra_corpus_seeds: 0 is not a seed >= 1"),
    ("extra_corpus_seeds", (2, -1), "task.extra_corpus_seeds: -1 is not a seed >= 1"),
    ("extra_corpus_seeds", "1,x", "task.extra_corpus_seeds: 'x' is not a seed >= 1"),
    ("extra_corpus_seeds", (1, True), "task.extra_corpus_seeds: True is not a seed"),
    ("extra_corpus_seeds", (3, 3), "task.extra_corpus_seeds: seed 3 is given twice"),
])
def test_bad_task_settings_are_named(key, value, message):
    task = dict(gaze.get_config("run").task)  # a plain dict: ConfigDicts refuse other types
    task[key] = value
    with pytest.raises(UserError, match=message):
        TaskSettings.from_config(task)


def test_task_settings_refuse_unknown_and_missing_fields():
    c = gaze.get_config("run")
    t = dict(c.task)
    with pytest.raises(UserError, match=r"unknown field\(s\) \['typo'\]"):
        TaskSettings.from_config({**t, "typo": 1})
    del t["scheme"]
    with pytest.raises(UserError, match=r"lacks field\(s\) \['scheme'\]"):
        TaskSettings.from_config(t)


def test_own_tables_keep_the_default_corpus_out(tmp_path):
    """A corpus directory holding tables that are not default sessions (your own videos') is
    not filled with the simulated corpus; an empty one or a partial default corpus is."""
    from experiments.gaze.pipeline import own_tables

    corpus = tmp_path / "corpus"
    assert own_tables(str(corpus)) == []
    corpus.mkdir()
    (corpus / "s01_teacher_6p.csv").write_text("")
    assert own_tables(str(corpus)) == []
    (corpus / "lab_2024_teacher.csv").write_text("")
    (corpus / "notes.txt").write_text("")
    assert own_tables(str(corpus)) == ["lab_2024_teacher"]


def test_undefined_metrics_are_null_in_json_rows():
    row = pipeline.json_row({"asm": np.float32(0.5), "sparc_yaw": float("nan"),
                             "r2": [1.0, np.inf], "agent": "ibc"})
    text = json.dumps(row, allow_nan=False)
    assert json.loads(text)["sparc_yaw"] is None and row["r2"] == [1.0, None]
    assert row["asm"] == 0.5 and row["null_metrics"]["names"] == ["sparc_yaw", "r2[1]"]
    assert pipeline.json_row({"asm": 1.0}) == {"asm": 1.0}


def test_the_report_reads_null_metrics_as_undefined():
    from experiments.gaze.report import aggregate

    rows = [{"design": "paper", "agent": "ibc", "facilitator_type": "teacher", "fold": 0,
             "num_episodes": 2, "asm": 1.0, "sparc_yaw": None},
            {"design": "paper", "agent": "ibc", "facilitator_type": "teacher", "fold": 1,
             "num_episodes": 2, "asm": 0.5, "sparc_yaw": -3.0}]
    out = aggregate(rows)[("paper", "ibc", "teacher")]
    assert out["asm"] == 0.75 and out["sparc_yaw"] == -3.0  # the mean of the defined ones
    assert np.isnan(aggregate(rows[:1])[("paper", "ibc", "teacher")]["sparc_yaw"])


@pytest.mark.parametrize("field", ["runs_dir", "data_dir", "results_dir"])
def test_an_output_directory_that_is_a_file_is_refused_before_any_work(tmp_path, field):
    from ibc_jax.io import FileSystemError

    c = tiny_config(tmp_path)
    (tmp_path / "file").write_text("")
    c.task[field] = str(tmp_path / "file")
    with pytest.raises(FileSystemError, match=rf"^task.{field} .*file: is a file, not a "
                                              "directory"):
        run(c, progress=False)
    assert not os.path.exists(c.task.corpus_dir)  # nothing built
