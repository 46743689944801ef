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
    md, csv_text = make_tables(rows)
    assert "(published)" not in md and "0.96" not in md
    assert "| Moderator |" not in md and "| moderator | 0.40 | 0.60 | 20 |" in md
    assert "| IBC paper | 0.40 | 0.20–0.60 |" in md           # ASM, then its range over folds
    assert "no published figures" in md
    assert ",0.96," not in csv_text


def test_write_report_swaps_the_whole_directory(tmp_path):
    """The report replaces the previous one as a whole: a stale file of the previous run is
    gone, and a failure while writing leaves the previous report untouched."""
    out = tmp_path / "results"
    out.mkdir()
    (out / "trajectories_old_fold0.png").write_bytes(b"old")
    (out / "tables.md").write_text("previous")
    rows = [row("ibc", "teacher", 0, 0.2)]
    write_report(rows, str(out))
    assert not (out / "trajectories_old_fold0.png").exists()
    assert "Table 1" in (out / "tables.md").read_text()
    before = sorted(os.listdir(out))
    with pytest.raises(KeyError):
        write_report([{"design": "paper"}], str(out))          # a malformed row
    assert sorted(os.listdir(out)) == before and "Table 1" in (out / "tables.md").read_text()
    assert [p for p in os.listdir(tmp_path) if p.startswith(".results")] == []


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
