import numpy as np
import pytest

from experiments.gaze.tables import aggregate, make_tables


def row(agent, ft, fold, asm, r2=0.5):
    return {"agent": agent, "facilitator_type": ft, "fold": fold, "asm": asm, "r2_pitch": r2,
            "r2_yaw": r2 / 2, "sparc_pitch": -2.0, "sparc_yaw": -3.0, "num_episodes": 10,
            "hold_asm": 0.1, "goal_distance": 0.3, "final_distance": 0.2}


def test_aggregate_folds_then_types():
    rows = [row("ibc", "teacher", 0, 0.2), row("ibc", "teacher", 1, 0.4),
            row("ibc", "musician", 0, 0.9), row("mse", "teacher", 0, 0.5)]
    agg = aggregate(rows)
    assert np.isclose(agg[("ibc", "teacher")]["asm"], 0.3)
    assert agg[("ibc", "teacher")]["num_episodes"] == 20
    assert np.isclose(agg[("ibc", "average")]["asm"], (0.3 + 0.9) / 2)   # mean over types
    assert ("mse", "musician") not in agg
    md, csv_text = make_tables(rows)
    assert "| Teacher | 0.30 | 0.50 | 0.96 | 0.92 | 20 |" in md
    assert "| Musician | 0.90 | – |" in md
    assert "asm,paper,teacher,ibc,0.3" in csv_text.replace("0.30000000000000004", "0.3")
    # A second design gets its own column pair, beside the first.
    other = [dict(r, design="chunks", asm=1.0) for r in rows]
    md, csv_text = make_tables(rows + other)
    assert "| Teacher | 0.30 | 0.50 | 1.00 | 1.00 | 0.96 | 0.92 | 20 |" in md
    assert np.isclose(aggregate(rows + other, "chunks")[("ibc", "average")]["asm"], 1.0)
    assert "asm,chunks,teacher,ibc,1.0" in csv_text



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
