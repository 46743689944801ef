"""End to end on a tiny corpus: corpus → shards → IBC + MSE → tables and plots (slow: jit), and
what a run directory is keyed by."""

import copy
import json
import os

import numpy as np
import pytest

from experiments.configs import gaze
from experiments.configs.gaze_ibc import get_config as ibc_config
from experiments.configs.gaze_mse import get_config as mse_config
from experiments.gaze import pipeline
from experiments.gaze.run import run
from ibc_jax.tasks.gaze import metrics
from ibc_jax.tasks.gaze.env import GazeParams, replay


def tiny_configs(tmp_path):
    g = gaze.get_config("run")
    g.corpus_dir = str(tmp_path / "corpus")
    g.data_dir = str(tmp_path / "tfds")
    g.runs_dir = str(tmp_path / "runs")
    g.results_dir = str(tmp_path / "results")
    g.num_frames = 450
    g.eval_episodes = 4
    g.types = ("teacher",)
    agents = []
    for get in (ibc_config, mse_config):
        c = get("run")
        c.train.num_steps = 20
        c.train.log_every = 10
        c.train.checkpoint_every = 10
        if c.agent == "ibc":
            c.langevin.num_iterations = 2
            c.inference.num_action_samples = 16  # the default design averages 16
        agents.append(c)
    return (*agents, g)


@pytest.mark.slow
def test_run_end_to_end(tmp_path):
    ibc, mse, g = tiny_configs(tmp_path)
    out = run(ibc, mse, g, progress=False)
    design = g.designs.split(",")[1]
    assert [(r["design"], r["agent"], r["facilitator_type"], r["fold"]) for r in out["rows"]] == [
        ("paper", "ibc", "teacher", 0), ("paper", "mse", "teacher", 0),
        (design, "ibc", "teacher", 0), (design, "mse", "teacher", 0)]
    md = (tmp_path / "results" / "tables.md").read_text()
    for r in out["rows"]:
        assert r["train_steps"] == 20 and r["num_episodes"] == 4 and r["fps"] == 30.0
        assert not set(r["train_sessions"]) & set(r["test_sessions"])
        # The reported metrics are the ones of the saved rollouts, recomputed.
        ro = np.load(os.path.join(r["workdir"], "rollouts.npz"))
        assert ro["pred"].shape == ro["true"].shape == (4, 50, 2) and float(ro["fps"]) == 30.0
        np.testing.assert_array_equal(ro["pred"][:, 0], ro["true"][:, 0])  # same start
        again = metrics.evaluate(ro["pred"], ro["true"], ro["goal"], float(ro["fps"]))
        for k in ("asm", "asm_reached", "r2_pitch", "r2_yaw", "sparc_pitch", "sparc_yaw",
                  "sparc_yaw_human", "final_distance", "sparc_joined_yaw"):
            assert r[k] == pytest.approx(again[k], nan_ok=True), k
        assert r["hold_asm"] == metrics.asm(ro["true"][:, 0], ro["goal"])
        # eval.json and the tables carry the same numbers.
        saved = json.load(open(os.path.join(r["workdir"], "eval.json")))
        assert saved["asm"] == r["asm"] and saved["r2_yaw"] == pytest.approx(r["r2_yaw"])
        assert r["workdir"].startswith(str(tmp_path / "runs"))
        assert 0 <= r["speaker_gaze_human"] <= 1 and r["shifts_per_episode_human"] > 0
    ibc_row, mse_row, ibc_d, mse_d = out["rows"]
    assert (f"| Teacher | {ibc_row['asm']:.2f} | {mse_row['asm']:.2f} | {ibc_d['asm']:.2f} | "
            f"{mse_d['asm']:.2f} | 0.96 | 0.92 | 4 |" in md)
    assert (f"| Teacher | {ibc_row['r2_pitch']:.2f} / {ibc_row['r2_yaw']:.2f} | "
            f"{mse_row['r2_pitch']:.2f} / {mse_row['r2_yaw']:.2f} | "
            f"{ibc_d['r2_pitch']:.2f} / {ibc_d['r2_yaw']:.2f} |" in md)
    res = tmp_path / "results"
    assert os.path.getsize(res / "trajectories_teacher_fold0.png") > 1000
    assert (res / "tables.csv").read_text().startswith("table,design,facilitator_type")
    rows = [json.loads(line) for line in open(res / "rows.jsonl")]
    assert [row["asm"] for row in rows] == [r["asm"] for r in out["rows"]]
    # The replayed ground truth of the evaluation episodes scores ASM 1 and R² ≈ 1.
    ro = np.load(os.path.join(mse_row["workdir"], "rollouts.npz"))
    builder = pipeline.write_shards(g)
    _, test_eps = pipeline.load_fold(builder, "teacher", 0)
    sel = pipeline.eval_subset(test_eps, g.eval_episodes, g.eval_seed)
    np.testing.assert_array_equal(sel.fac, ro["true"])
    truth = np.asarray(replay(GazeParams.create(sel, sel.actions), sel.actions))
    replayed = metrics.evaluate(truth, sel.fac, sel.goal, sel.fps)
    assert replayed["asm"] == 1.0 and min(replayed["r2_pitch"], replayed["r2_yaw"]) > 0.999
    # A second run reuses the checkpoints (no training) and reports the same numbers.
    again = run(ibc, mse, g, progress=False)
    for a, b in zip(again["rows"], out["rows"], strict=True):
        assert a["workdir"] == b["workdir"] and a["asm"] == b["asm"]
        assert a["sparc_yaw"] == pytest.approx(b["sparc_yaw"], nan_ok=True)


def test_run_directories_are_keyed_by_what_the_agent_uses(tmp_path):
    """An IBC-only edit, an evaluation setting or an output directory leave the MSE run
    directory where it is; the agent's own sections and the data settings move it."""
    _, mse, g = tiny_configs(tmp_path)
    tag = pipeline.run_tag(pipeline.run_record(mse, g))
    assert "langevin" not in mse and "ibc" not in pipeline.run_record(mse, g)
    for key, value in (("eval_episodes", 7), ("results_dir", "elsewhere"), ("types", ())):
        g2 = copy.deepcopy(g)
        g2[key] = value
        assert pipeline.run_tag(pipeline.run_record(mse, g2)) == tag, key
    for key, value in (("stride", 10), ("max_gap", 3)):
        g2 = copy.deepcopy(g)
        g2[key] = value
        assert pipeline.run_tag(pipeline.run_record(mse, g2)) != tag, key
    from ibc_jax.tasks.gaze.design import GazeDesign
    for design in (GazeDesign(time_to_go=True), GazeDesign(action="setpoint"),
                   GazeDesign(horizon=4, execute=2)):
        assert pipeline.run_tag(pipeline.run_record(mse, g, design)) != tag, design
    wider = mse_config("run")
    wider.train.num_steps, wider.train.log_every, wider.train.checkpoint_every = 20, 10, 10
    assert pipeline.run_tag(pipeline.run_record(wider, g)) == tag
    wider.network.width = 64
    assert pipeline.run_tag(pipeline.run_record(wider, g)) != tag
    # Data-parallel training (several devices) gets its own directory; one device keeps it.
    assert pipeline.run_tag(pipeline.run_record(mse, g, devices=1)) == tag
    assert pipeline.run_record(mse, g, devices=2)["devices"] == 2
    assert pipeline.run_tag(pipeline.run_record(mse, g, devices=2)) != tag


DATA_PARALLEL_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
import jax
from experiments.gaze.run import run
from tests.gaze.test_run import tiny_configs
import pathlib
assert jax.device_count() == 2, jax.devices()
ibc, mse, g = tiny_configs(pathlib.Path({tmp!r}))
g.designs = "paper"
for row in run(ibc, mse, g, progress=False)["rows"]:
    print("WORKDIR", row["workdir"], row["train_steps"])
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
           "--config=experiments/configs/gaze_ibc.py:run", f"--gaze_config.corpus_dir={corpus}",
           f"--gaze_config.data_dir={tmp_path / 'tfds'}", f"--gaze_config.runs_dir={tmp_path}"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: gaze_config.corpus_dir") and corpus in last, last


def test_bad_gaze_settings_are_named():
    from ibc_jax.errors import UserError

    for key, value, message in (("folds", (2,), r"gaze_config.folds must be among \(0, 1\)"),
                                ("types", ("poet",), "gaze_config.types must be among"),
                                ("eval_episodes", 0, "gaze_config.eval_episodes must be >= 1"),
                                ("scheme", "loo", "gaze_config.scheme must be one of")):
        g = gaze.get_config("run")
        g[key] = value
        with pytest.raises(UserError, match=message):
            pipeline.check_configs(mse_config("run"), g)
    g = gaze.get_config("run")
    del g["require_participants"]
    pipeline.check_configs(mse_config("run"), g)  # a config without the field: the paper's rule
    assert pipeline.shard_config(g).require_participants is True
    g.require_participants = "no"
    with pytest.raises(UserError, match="gaze_config.require_participants must be True or "
                                        "False, got 'no'"):
        pipeline.check_configs(mse_config("run"), g)


def test_own_tables_keep_the_default_corpus_out(tmp_path):
    """A corpus directory holding tables that are not default sessions (your own videos') is
    not filled with the simulated corpus; an empty one or a partial default corpus is."""
    from experiments.gaze.run import own_tables

    corpus = tmp_path / "corpus"
    assert own_tables(str(corpus)) == []
    corpus.mkdir()
    (corpus / "s01_teacher_6p.csv").write_text("")
    assert own_tables(str(corpus)) == []
    (corpus / "lab_2024_teacher.csv").write_text("")
    (corpus / "notes.txt").write_text("")
    assert own_tables(str(corpus)) == ["lab_2024_teacher"]


def test_undefined_metrics_are_null_in_json_rows():
    from experiments.gaze.tables import json_row

    row = json_row({"asm": np.float32(0.5), "sparc_yaw": float("nan"), "r2": [1.0, np.inf],
                    "agent": "ibc"})
    text = json.dumps(row, allow_nan=False)
    assert json.loads(text)["sparc_yaw"] is None and row["r2"] == [1.0, None]
    assert row["asm"] == 0.5 and row["null_metrics"]["names"] == ["sparc_yaw", "r2[1]"]
    assert json_row({"asm": 1.0}) == {"asm": 1.0}


def test_tables_read_null_metrics_as_undefined():
    from experiments.gaze.tables import aggregate

    rows = [{"agent": "ibc", "facilitator_type": "teacher", "num_episodes": 2, "asm": 1.0,
             "sparc_yaw": None}, {"agent": "ibc", "facilitator_type": "teacher",
                                  "num_episodes": 2, "asm": 0.5, "sparc_yaw": -3.0}]
    out = aggregate(rows)[("ibc", "teacher")]
    assert out["asm"] == 0.75 and np.isnan(out["sparc_yaw"])


def test_an_inference_variant_evaluates_its_source_checkpoints(tmp_path, monkeypatch):
    """A `checkpoints_of` design trains nothing: it evaluates the source design's run
    directory with its own inference settings and writes its evaluation elsewhere."""
    from experiments.configs import gaze_designs

    monkeypatch.setitem(gaze_designs.DESIGNS, "paper_mean2", dict(
        checkpoints_of="paper", ibc={"inference.average": 2}))
    from data_prep.gaze.simulator import build_corpus

    ibc, _, g = tiny_configs(tmp_path)
    build_corpus(g.corpus_dir, g.num_frames)
    builder = pipeline.write_shards(g)
    src = pipeline.train_eval(ibc, g, builder, "teacher", 0, progress=False, design="paper")
    var = pipeline.train_eval(ibc, g, builder, "teacher", 0, progress=False,
                              design="paper_mean2")
    assert var["checkpoints"] == src["workdir"] == src["checkpoints"]
    assert var["workdir"] != src["workdir"] and var["train_steps"] == src["train_steps"] == 20
    assert not os.path.exists(os.path.join(var["workdir"], "checkpoints"))
    record = json.load(open(os.path.join(var["workdir"], "operative_config.json")))
    assert record["inference"]["average"] == 2 and record["checkpoints"] == src["workdir"]
    src_pred = np.load(os.path.join(src["workdir"], "rollouts.npz"))["pred"]
    var_pred = np.load(os.path.join(var["workdir"], "rollouts.npz"))["pred"]
    assert not np.array_equal(src_pred, var_pred)  # the averaged plans differ
    assert json.load(open(os.path.join(src["workdir"], "eval.json")))["asm"] == src["asm"]


@pytest.mark.parametrize("entry, match", [
    (dict(checkpoints_of="nowhere"), "must name a design that trains"),
    (dict(checkpoints_of="paper", design={"time_to_go": True}), "drop \\['time_to_go'\\]"),
    (dict(checkpoints_of="paper", ibc={"langevin.num_iterations": 3}), "may override only"),
    (dict(checkpoints_of="paper", mse={"network.width": 8}), "may override only"),
])
def test_bad_inference_variants_are_named(monkeypatch, entry, match):
    from experiments.configs import gaze_designs
    from ibc_jax.errors import UserError

    monkeypatch.setitem(gaze_designs.DESIGNS, "bad_variant", entry)
    with pytest.raises(UserError, match=match) as err:
        gaze_designs.get("bad_variant")
    assert "bad_variant" in str(err.value)


def test_new_design_fields_at_their_default_keep_run_directories(tmp_path):
    """`servo_omega` (added after runs were recorded) is absent from a record at its default
    300 rad/s, so earlier run directories keep their hash; another value moves the run."""
    from ibc_jax.tasks.gaze.design import GazeDesign

    _, mse, g = tiny_configs(tmp_path)
    record = pipeline.run_record(mse, g, GazeDesign(action="setpoint"))
    assert "servo_omega" not in record["data"]["design"]
    soft = pipeline.run_record(mse, g, GazeDesign(action="setpoint", servo_omega=30.0))
    assert soft["data"]["design"]["servo_omega"] == 30.0
    assert pipeline.run_tag(soft) != pipeline.run_tag(record)


@pytest.mark.parametrize("field", ["runs_dir", "data_dir", "results_dir"])
def test_an_output_directory_that_is_a_file_is_refused_before_any_work(tmp_path, field):
    from ibc_jax.io import FileSystemError

    ibc, mse, g = tiny_configs(tmp_path)
    (tmp_path / "file").write_text("")
    g[field] = str(tmp_path / "file")
    with pytest.raises(FileSystemError, match=rf"^gaze_config.{field} .*file: is a file, not a "
                                              "directory"):
        run(ibc, mse, g, progress=False)
    assert not os.path.exists(g.corpus_dir)  # nothing built
