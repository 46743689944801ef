"""The video job's parts folder (`data_prep.video.parts`): a part round-trips, a file of another
layout is refused naming it, and the paths are where the docs say."""

from pathlib import Path

import pytest

from data_prep.gaze import table as gaze_table
from data_prep.video import decode, parts


def test_a_part_round_trips_its_rows_and_a_missing_last_newline_is_restored(tmp_path):
    out = str(tmp_path / "gaze.csv")
    path = parts.part_path(out, 7)
    assert path == Path(out + ".parts") / "part-000007.csv" and path.parent == parts.parts_dir(out)
    path.parent.mkdir()
    rows = ["0,0,0.1,-0.2,1,0.9,1.0,0.0,0.3,0\n", "0,1,nan,nan,0,0.0,nan,nan,nan,-1\n"]
    parts.write_part(path, rows)
    assert path.read_text().startswith(parts.PART_HEADER)
    assert parts.read_part(path) == rows
    assert all(r.count(",") + 1 == parts.PART_FIELDS for r in rows)
    path.write_text(parts.PART_HEADER + rows[0] + rows[1].rstrip("\n"))
    assert parts.read_part(path) == rows
    assert not list(path.parent.glob("*.tmp-*"))  # written atomically: no temp file left


def test_a_file_of_another_layout_is_refused_naming_it(tmp_path):
    path = tmp_path / "gaze.csv.parts" / "part-000000.csv"
    path.parent.mkdir()
    path.write_text("frame,person,yaw,pitch\n0,0,0.1,0.2\n")
    with pytest.raises(decode.VideoError, match=r"part-000000\.csv: not a part file"):
        parts.read_part(path)


def test_the_merge_record_holds_while_table_and_sidecar_are_unchanged(tmp_path):
    out = str(tmp_path / "gaze.csv")
    Path(out).write_text("a table\n")
    Path(gaze_table.meta_path(out)).write_text("{}")
    parts.parts_dir(out).mkdir()
    assert not parts.is_merged(out, 100)                       # no record
    (parts.parts_dir(out) / parts.DONE).write_text("{not json")
    assert not parts.is_merged(out, 100)                       # an unreadable record
    parts.write_merged(out, 100)
    assert parts.is_merged(out, 100) and not parts.is_merged(out, 99)
    Path(gaze_table.meta_path(out)).write_text('{"edited": 1}')
    assert not parts.is_merged(out, 100)                       # the sidecar changed since
