"""The dimension sweep on the tiny schedule: every (dim, agent) runs once, outputs are written,
finished runs are reused."""

import csv
import json
import os
import subprocess
import sys

import pytest

from experiments.particle import pipeline, sweep


@pytest.mark.slow
def test_sweep_writes_table_and_plot_and_reuses_runs(tmp_path, monkeypatch):
    kwargs = dict(dims=["1", "2"], agents=["ibc", "mse"], ibc_config="particle_ibc_dfo",
                  num_steps=3, eval_episodes=2, root_dir=str(tmp_path / "runs"),
                  dataset_path=str(tmp_path / "tfds"), out_dir=str(tmp_path / "out"),
                  schedule="tiny")
    rows = sweep.sweep(**kwargs)
    assert [(r["agent"], r["dim"]) for r in rows] == [("ibc_dfo", 1), ("mse", 1), ("ibc_dfo", 2),
                                                      ("mse", 2)]
    for r in rows:
        config = "particle_ibc_dfo" if r["agent"] == "ibc_dfo" else "particle_mse"
        assert r["config"] == f"{config}:tiny"
        results = json.load(open(tmp_path / "runs" / config / f"dim_{r['dim']}_steps_3_tiny" /
                                 "results.json"))
        assert r["steps"] == results["steps"] == 3 and r["eval_episodes"] == 2
        assert r["success"] == round(results["eval/success"], 3)
    with open(tmp_path / "out" / "particle_sweep.csv") as f:
        table = list(csv.DictReader(f))
    assert [(t["agent"], t["dim"]) for t in table] == [("ibc_dfo", "1"), ("mse", "1"),
                                                      ("ibc_dfo", "2"), ("mse", "2")]
    md = (tmp_path / "out" / "particle_sweep.md").read_text()
    assert "particle_ibc_dfo:tiny" in md and md.count("\n| ibc_dfo |") == 2
    assert os.path.getsize(tmp_path / "out" / "particle_sweep.png") > 1000
    assert os.path.isfile(tmp_path / "runs" / "particle_ibc_dfo" / "dim_2_steps_3_tiny" / "results.json")

    def must_not_train(*args, **kw):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(pipeline, "train_eval", must_not_train)
    assert sweep.sweep(**kwargs) == rows


def _row(agent, dim, success):
    return {"agent": agent, "config": f"particle_{agent}:cpu", "dim": dim, "success": success,
            "avg_final_dist_second_goal": 0.1, "steps": 5000, "train_s": 1.0, "eval_s": 2.0,
            "eval_episodes": 50}


def test_a_sweep_keeps_the_other_configs_rows_and_replaces_its_own(tmp_path, monkeypatch):
    out = str(tmp_path / "out")
    old = [_row("ibc_dfo", 1, 0.84), _row("mse", 1, 0.34), _row("ibc_dfo", 2, 0.5)]
    sweep.write_outputs(old, out, "old")
    assert sweep.read_table(out) == old  # the CSV round-trips, numbers parsed

    trained = []

    def fake_run_one(config_name, dim, *args):
        trained.append((config_name, dim))
        return {"eval/success": 0.9 if "ibc" in config_name else 0.1,
                "eval/avg_final_dist_second_goal": 0.05, "steps": 7, "train_s": 3.0,
                "eval_s": 4.0, "eval_episodes": 5}

    monkeypatch.setattr(sweep, "run_one", fake_run_one)
    new = sweep.sweep(dims=["1"], agents=["ibc", "mse"], ibc_config="particle_ibc_langevin",
                      num_steps=7, eval_episodes=5, root_dir=str(tmp_path), dataset_path="x",
                      out_dir=out, schedule="cpu")
    assert trained == [("particle_ibc_langevin", 1), ("particle_mse", 1)]
    table = sweep.read_table(out)
    by_key = {(r["agent"], r["dim"]): r for r in table}
    # DFO rows kept, the old MSE 1-D row replaced, the Langevin row added.
    assert set(by_key) == {("ibc_dfo", 1), ("ibc_dfo", 2), ("ibc_langevin", 1), ("mse", 1)}
    assert by_key[("ibc_dfo", 1)] == old[0] and by_key[("ibc_dfo", 2)] == old[2]
    assert by_key[("mse", 1)]["success"] == 0.1 and by_key[("mse", 1)]["steps"] == 7
    assert by_key[("ibc_langevin", 1)]["config"] == "particle_ibc_langevin:cpu"
    assert [r["agent"] for r in new] == ["ibc_langevin", "mse"]
    assert [r["dim"] for r in table] == sorted(r["dim"] for r in table)


def test_a_table_that_is_not_a_sweep_is_named(tmp_path):
    (tmp_path / "particle_sweep.csv").write_text("name,value\na,1\n")
    with pytest.raises(ValueError, match="particle_sweep.csv: not a sweep table"):
        sweep.read_table(str(tmp_path))
    (tmp_path / "particle_sweep.csv").write_text("agent,dim,success\nmse,two,0.5\n")
    with pytest.raises(ValueError, match="particle_sweep.csv:2"):
        sweep.read_table(str(tmp_path))


@pytest.mark.parametrize("script, flag", [("experiments.particle.sweep", "--ibc_config"),
                                          ("experiments.particle.closed_loop", "--run_dir")])
def test_scripts_define_their_flags(script, flag):
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-m", script, "--helpshort"], cwd=root,
                         capture_output=True, text=True, timeout=300)
    # absl's help flags exit with status 1 after printing; a bad flag definition raises instead.
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    assert flag in out.stdout


@pytest.mark.parametrize("kwargs, match", [({"dims": ["two"]}, "--dims"), ({"dims": ["0"]}, "--dims"),
                                           ({"agents": ["mdn"]}, "--agents")])
def test_bad_sweep_arguments_are_named(kwargs, match, tmp_path):
    args = dict(dims=["1"], agents=["ibc"], ibc_config="particle_ibc_dfo", num_steps=1,
                eval_episodes=1, root_dir=str(tmp_path), dataset_path=str(tmp_path),
                out_dir=str(tmp_path / "out"), schedule="tiny")
    with pytest.raises(ValueError, match=match):
        sweep.sweep(**{**args, **kwargs})
    assert not (tmp_path / "out").exists()  # nothing written
