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
    assert [(r["agent"], r["dim"]) for r in rows] == [("ibc", 1), ("mse", 1), ("ibc", 2), ("mse", 2)]
    for r in rows:
        config = "particle_ibc_dfo" if r["agent"] == "ibc" else "particle_mse"
        results = json.load(open(tmp_path / "runs" / config / f"dim_{r['dim']}_steps_3_tiny" /
                                 "results.json"))
        assert r["steps"] == results["steps"] == 3 and r["eval_episodes"] == 2
        assert r["success"] == round(results["eval/success"], 3)
    with open(tmp_path / "out" / "particle_sweep.csv") as f:
        table = list(csv.DictReader(f))
    assert [(t["agent"], t["dim"]) for t in table] == [("ibc", "1"), ("mse", "1"), ("ibc", "2"),
                                                      ("mse", "2")]
    md = (tmp_path / "out" / "particle_sweep.md").read_text()
    assert "particle_ibc_dfo:tiny" in md and md.count("\n| ibc |") == 2
    assert os.path.getsize(tmp_path / "out" / "particle_sweep.png") > 1000
    assert os.path.isfile(tmp_path / "runs" / "particle_ibc_dfo" / "dim_2_steps_3_tiny" / "results.json")

    def must_not_train(*args, **kw):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(pipeline, "train_eval", must_not_train)
    assert sweep.sweep(**kwargs) == rows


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
