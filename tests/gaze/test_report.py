"""The report (`experiments.gaze.report`): aggregation over folds then labels, the summary and
the paper's tables, published figures only beside the simulated corpus, and the atomic swap."""

import os

import numpy as np
import pytest

from experiments.gaze.report import aggregate, make_tables, write_report


def row(agent, ft, fold, asm, r2=0.5, design="paper", corpus="simulated"):
    return {"design": design, "agent": agent, "facilitator_type": ft, "fold": fold, "asm": asm,
            "r2_pitch": r2, "r2_yaw": r2 / 2, "sparc_pitch": -2.0, "sparc_yaw": -3.0,
            "num_episodes": 10, "goal_distance": 0.3, "final_distance": 0.2, "corpus": corpus}


def test_aggregate_folds_then_labels():
    rows = [row("ibc", "teacher", 0, 0.2), row("ibc", "teacher", 1, 0.4),
            row("ibc", "musician", 0, 0.9), row("mse", "teacher", 0, 0.5),
            row("hold", "teacher", 0, 0.1, design="scripted"),
            row("hold", "teacher", 1, 0.1, design="scripted")]
    agg = aggregate(rows)
    assert np.isclose(agg[("paper", "ibc", "teacher")]["asm"], 0.3)
    assert agg[("paper", "ibc", "teacher")]["num_episodes"] == 20
    assert np.isclose(agg[("paper", "ibc", "average")]["asm"], (0.3 + 0.9) / 2)  # over labels
    assert ("paper", "mse", "musician") not in agg
    md, csv_text = make_tables(rows)
    assert "| Teacher | 0.30 | 0.50 | 0.96 | 0.92 | 20 | 0.10 |" in md
    assert "| Musician | 0.90 | – |" in md
    assert "asm,paper,teacher,ibc,0.3" in csv_text.replace("0.30000000000000004", "0.3")
    assert "| IBC paper | 0.60 |" in md and "| hold | 0.10 |" in md
    assert "| IBC (published) | 0.96 |" in md
    # A second design gets its own column pair, beside the first.
    other = [dict(r, design="chunks", asm=1.0) for r in rows if r["design"] == "paper"]
    md, csv_text = make_tables(rows + other)
    assert "| Teacher | 0.30 | 0.50 | 1.00 | 1.00 | 0.96 | 0.92 | 20 | 0.10 |" in md
    assert np.isclose(aggregate(rows + other)[("chunks", "ibc", "average")]["asm"], 1.0)
    assert "asm,chunks,teacher,ibc,1.0" in csv_text


def test_a_recorded_corpus_gets_no_published_figures_but_the_fold_spread():
    rows = [row("ibc", "moderator", 0, 0.2, corpus="recorded"),
            row("ibc", "moderator", 1, 0.6, corpus="recorded"),
            row("mse", "moderator", 0, 0.5, corpus="recorded"),
            row("mse", "moderator", 1, 0.7, corpus="recorded")]
    for r in rows:
        r.update(train_sessions=["a"] if r["fold"] == 0 else ["b", "c"],
                 test_sessions=["b", "c"] if r["fold"] == 0 else ["a"], test_episodes=40)
    md, csv_text = make_tables(rows)
    assert "(published)" not in md and "0.96" not in md
    assert "| Moderator |" not in md and "| moderator | 0.40 | 0.60 | 20 |" in md
    assert "| IBC paper | 0.40 | 0.20–0.60 |" in md           # ASM, then its range over folds
    assert "no published figures" in md
    assert ",0.96," not in csv_text
    # Per fold: the spread, and what each figure rests on; a warning for one-session folds.
    assert "### Per fold" in md and "| IBC paper | moderator | 1 | 0.60 |" in md
    assert "moderator fold 0 trains on one session (a)" in md


@pytest.mark.parametrize("content, message", [(None, "cannot read"), ("", "no eval rows"),
                                              ('{"a": 1}\nnot json\n', "line 2: not JSON"),
                                              ("[1, 2]\n", "line 1: expected a JSON object")])
def test_make_tables_names_a_bad_rows_file(tmp_path, content, message):
    from experiments.gaze.make_tables import read_rows
    from ibc_jax.errors import UserError

    path = tmp_path / "rows.jsonl"
    if content is not None:
        path.write_text(content)
    with pytest.raises(UserError, match=message):
        read_rows(str(path))


def _rows_with_rollouts(tmp_path, types=("teacher",)):
    rows = []
    for ft in types:
        for agent in ("ibc", "mse"):
            workdir = tmp_path / "runs" / f"{agent}_{ft}"
            workdir.mkdir(parents=True)
            pred = np.zeros((3, 50, 2))
            np.savez(workdir / "rollouts.npz", pred=pred, true=pred, goal=pred[:, -1],
                     session=np.array(["s"] * 3), start=np.arange(3), fps=30.0)
            rows.append(dict(row(agent, ft, 0, 0.5), workdir=str(workdir)))
    return rows


def test_write_report_replaces_the_whole_results_set(tmp_path):

    out = tmp_path / "results"
    md, plots = write_report(_rows_with_rollouts(tmp_path, ("teacher", "musician")), str(out))
    assert sorted(os.listdir(out)) == ["rows.jsonl", "tables.csv", "tables.md",
                                       "trajectories_musician_fold0.png",
                                       "trajectories_teacher_fold0.png"]
    assert all(os.path.isfile(p) and os.path.dirname(p) == str(out) for p in plots)
    # A later run of one type: its set only, no plot of the previous run beside its tables.
    write_report(_rows_with_rollouts(tmp_path / "later"), str(out))
    assert sorted(os.listdir(out)) == ["rows.jsonl", "tables.csv", "tables.md",
                                       "trajectories_teacher_fold0.png"]
    assert sorted(os.listdir(tmp_path)) == ["later", "results", "runs"]


def test_a_kill_during_the_report_leaves_the_previous_set_untouched(tmp_path, monkeypatch):
    from experiments.gaze import report as tables

    out = tmp_path / "results"
    tables.write_report(_rows_with_rollouts(tmp_path), str(out))
    before = {n: (out / n).read_bytes() for n in os.listdir(out)}

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(tables, "plot_trajectories", killed)  # after the tables are written
    with pytest.raises(KeyboardInterrupt):
        tables.write_report(_rows_with_rollouts(tmp_path / "new", ("musician",)), str(out))
    assert {n: (out / n).read_bytes() for n in os.listdir(out)} == before
    assert sorted(os.listdir(tmp_path)) == ["new", "results", "runs"]  # no temp directory


def test_write_report_refuses_a_directory_holding_other_files(tmp_path):
    from ibc_jax.io import FileSystemError

    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "notes.md").write_text("mine")
    with pytest.raises(FileSystemError, match=r"holds \['notes.md'\]"):
        write_report(_rows_with_rollouts(tmp_path), str(tmp_path / "results"))
    assert os.listdir(tmp_path / "results") == ["notes.md"]


def test_the_summary_shows_the_timing_error_and_the_constant_crossing_beside_it():
    rows = [dict(row("ibc", "teacher", 0, 1.0), timing_mae_frames=11.0,
                 timing_constant_mae_frames=12.0),
            dict(row("ibc", "teacher", 1, 1.0), timing_mae_frames=9.0,
                 timing_constant_mae_frames=13.0),
            row("ramp", "teacher", 0, 1.0, design="scripted")]
    md, _ = make_tables(rows)
    lines = md.splitlines()
    header = next(ln for ln in lines if ln.startswith("| policy |"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    ibc = next(ln for ln in lines if ln.startswith("| IBC paper |"))
    human = next(ln for ln in lines if ln.startswith("| human |"))
    for line in (ibc, human):
        assert len(line.strip("|").split("|")) == len(cols)
    at = cols.index("timing MAE (frames)")
    assert ibc.strip("|").split("|")[at].strip() == "10.0"
    assert human.strip("|").split("|")[at].strip() == "0"
    assert "knowing nothing of when, misses by 12.5." in md
    # Rows made before the timing error: a dash, and no constant line.
    md_old, _ = make_tables([row("ibc", "teacher", 0, 1.0)])
    assert "misses by" not in md_old
