"""The video job's parts folder (`data_prep.video.parts`): a part round-trips, a file of another
layout is refused naming it, the paths are where the docs say, and the rows written merge back
into the gaze table with the same numbers."""

from pathlib import Path

import numpy as np
import pytest

from data_prep.gaze import table as gaze_table
from data_prep.video import decode, parts
from data_prep.video import seats as seats_lib
from data_prep.video.seat_faces import FacePick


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


def _merge(lines, seats, stride=2, gaze=True):
    return parts.merge_parts(parts.MergeInputs(
        lines=lines, seats=seats, fps=30.0, stride=stride, video="v.mp4", tag="l2cs-test",
        gaze_available=gaze, frame_size=(1920, 960), frames={"frames_declared": 6,
                                                             "frames_decoded": 6},
        parts=Path("gaze.csv.parts")))


def test_rows_written_by_part_rows_merge_back_into_the_same_numbers():
    seats = seats_lib.Seats((0.0, 2.0, -2.0), (0.1, 0.0, -0.1), facilitator=1,
                            names=("a", "b", "c"), facilitator_type="teacher")
    rng = np.random.default_rng(0)
    yaw, pitch = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    picks = [[FacePick(0.3 * k, -0.1 * s, 0.2 + 0.01 * k, 0.9, track=s, box=(0, 0, 1, 1))
              if (k + s) % 3 else None for s in range(3)] for k in range(3)]
    yaw[2, 1] = np.nan                            # a face found but no gaze estimated
    lines = parts.part_rows([0, 2, 4], picks, yaw, pitch)
    assert len(lines) == 9 and all(ln.count(",") + 1 == parts.PART_FIELDS for ln in lines)
    table = _merge(lines, seats)
    found = np.array([[p is not None for p in frame] for frame in picks])
    assert table.num_frames == 3 and table.num_people == 3 and table.fps == 15.0
    # repr() cells: every float comes back bit for bit.
    np.testing.assert_array_equal(table.yaw, yaw)
    np.testing.assert_array_equal(table.pitch, pitch)
    np.testing.assert_array_equal(table.valid, found & np.isfinite(yaw))
    want_box = np.array([[(p.theta, p.phi, p.width) if p else (np.nan,) * 3 for p in frame]
                         for frame in picks])
    np.testing.assert_array_equal(table.face_box, want_box)
    np.testing.assert_array_equal(table.confidence, np.where(found, 0.9, 0.0))
    coverage = (found & np.isfinite(yaw)).mean(0)
    assert [table.extra["coverage"][str(s)] for s in range(3)] == list(coverage)
    assert table.extra["face_tracks"] == {"0": 1, "1": 1, "2": 1}
    assert table.facilitator_person == 1 and table.facilitator_type == "teacher"
    # Detection only: every row invalid, the detection score kept as confidence.
    blind = _merge(parts.part_rows([0, 2, 4], picks, np.full((3, 3), np.nan),
                                   np.full((3, 3), np.nan)), seats, gaze=False)
    assert not blind.valid.any() and blind.extra["gaze_available"] is False
    np.testing.assert_array_equal(blind.confidence, table.confidence)


def test_merge_refuses_rows_that_skip_a_frame_or_a_seat():
    seats = seats_lib.Seats((0.0, 2.0), (0.0, 0.0), facilitator_type="teacher")
    nan = np.full((2, 2), np.nan)
    lines = parts.part_rows([0, 4], [[None, None], [None, None]], nan, nan)
    with pytest.raises(decode.VideoError, match=r"gaze\.csv\.parts: part files do not hold "
                                                r"video frames 0, 2, 4, \.\.\. \(stride 2\) "
                                                r"for each of the 2 seats"):
        _merge(lines, seats)
    with pytest.raises(decode.VideoError, match=r"not of this pipeline's layout"):
        _merge(lines[:3], seats)
    with pytest.raises(decode.VideoError, match=r"v\.mp4': no frames decoded"):
        _merge([], seats)
