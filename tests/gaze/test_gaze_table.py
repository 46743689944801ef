import os

import numpy as np
import pytest

from data_prep.gaze.table import (
    COLUMNS,
    GazeTableError,
    from_world,
    meta_path,
    read_table,
    to_world,
    write_table,
)
from tests.gaze.conftest import small_table


def test_round_trip(tmp_path, table):
    table.valid[2, 1] = False
    table.seat_azimuths_rad = np.array([0.0, 1.5, 3.0, -1.5])
    path = str(tmp_path / "s.csv")
    write_table(table, path)
    back = read_table(path)
    assert back.valid[2, 1] == 0 and np.isnan(back.yaw[2, 1])
    ok = table.valid
    np.testing.assert_allclose(back.yaw[ok], table.yaw[ok], atol=1e-6)
    np.testing.assert_allclose(back.pitch[ok], table.pitch[ok], atol=1e-6)
    assert back.meta() == table.meta()
    with open(path) as f:
        header = f.readline().strip().split(",")
        first = f.readline().strip().split(",")
    assert tuple(header) == COLUMNS
    assert first[:4] == ["0", "0.000000", "0", "facilitator"]


def test_read_errors_name_line_and_column(tmp_path, table):
    path = str(tmp_path / "s.csv")
    write_table(table, path)
    lines = open(path).read().splitlines()
    cells = lines[5].split(",")
    cells[5] = "abc"  # yaw of the 5th data row
    lines[5] = ",".join(cells)
    open(path, "w").write("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=r"s\.csv: line 6, column 'yaw'"):
        read_table(path)


def test_missing_sidecar_and_bad_role(tmp_path, table):
    path = str(tmp_path / "s.csv")
    write_table(table, path)
    text = open(path).read().replace("0,facilitator", "0,participant", 1)
    open(path, "w").write(text)
    with pytest.raises(GazeTableError, match="line 2, column 'role'"):
        read_table(path)
    import os
    os.remove(meta_path(path))
    with pytest.raises(GazeTableError, match="sidecar"):
        read_table(path)


def test_validate_rejects_out_of_range():
    t = small_table()
    t.confidence[1, 2] = 1.5
    with pytest.raises(GazeTableError, match="confidence"):
        t.validate()


def test_world_geometry_reference_case():
    # Gaze (0, 0) for a face at azimuth 100°, elevation 20° points back at the camera.
    az, el = to_world(0.0, 0.0, np.deg2rad(100), np.deg2rad(20))
    np.testing.assert_allclose(np.rad2deg([az, el]), [-80.0, -20.0], atol=1e-9)
    y, p = from_world(az, el, np.deg2rad(100), np.deg2rad(20))
    np.testing.assert_allclose([y, p], [0.0, 0.0], atol=1e-9)


def test_extra_meta_and_no_gaze_rows(tmp_path, table):
    """Extra sidecar keys round-trip; a table with no gaze at all (valid = 0, NaN angles, a
    face-detection confidence) is valid and yields no episodes rather than an error."""
    from data_prep.gaze.windows import make_episodes

    table.extra = {"gaze_available": False, "coverage": {"0": 0.5}, "fps": "ignored"}
    table.yaw[:] = np.nan
    table.pitch[:] = np.nan
    table.valid[:] = False
    path = str(tmp_path / "s.csv")
    write_table(table, path)
    back = read_table(path)
    assert back.extra == {"gaze_available": False, "coverage": {"0": 0.5}}
    assert back.fps == 30.0 and back.meta()["fps"] == 30.0
    assert not back.valid.any() and np.isnan(back.yaw).all()
    np.testing.assert_allclose(back.confidence, 0.9)
    eps, counts = make_episodes(back, length=4, stride=1)
    assert len(eps) == 0 and counts["invalid_frames"] == back.valid.size
    bad = small_table()
    bad.yaw[0, 0] = np.nan  # NaN gaze on a valid row is refused
    with pytest.raises(GazeTableError, match="yaw is not finite on a valid row"):
        bad.validate()


def _written(tmp_path, table=None):
    path = str(tmp_path / "s.csv")
    write_table(table or small_table(), path)
    return path


def _edit_meta(path, **fields):
    import json

    meta = json.load(open(meta_path(path)))
    meta.update(fields)
    with open(meta_path(path), "w") as f:
        json.dump(meta, f)


def _edit_cell(path, data_row, column, text):
    lines = open(path).read().splitlines()
    cells = lines[data_row + 1].split(",")
    cells[COLUMNS.index(column)] = text
    lines[data_row + 1] = ",".join(cells)
    open(path, "w").write("\n".join(lines) + "\n")


@pytest.mark.parametrize("field, value, message", [
    ("num_people", 0, r"'num_people'.*integer >= 2.*0"),
    ("num_people", "four", r"'num_people'.*'four'"),
    ("num_people", 4.5, r"'num_people'.*4\.5"),
    ("fps", "thirty", r"'fps'.*positive number.*'thirty'"),
    ("fps", None, r"'fps'.*None"),
    ("fps", -30, r"'fps'.*-30"),
    ("seat_azimuths_rad", ["0", "1.5", "3", "4.5"], r"'seat_azimuths_rad'.*'0'"),
    ("seat_azimuths_rad", [0.0, 1.0], r"'seat_azimuths_rad'.*4 numbers.*2"),
    ("facilitator_person", "0", r"'facilitator_person'.*'0'"),
    ("facilitator_person", 4, r"'facilitator_person'.*\[0, 4\).*4"),
    ("facilitator_type", "Head Coach", r"'facilitator_type' must be lower-case letters.*"
                                       r"TFDS splits.*'Head Coach'"),
    ("facilitator_type", 3, r"'facilitator_type' must be a string, got 3"),
    ("source", 3, r"'source'.*string.*3"),
])
def test_bad_sidecar_field_named(tmp_path, field, value, message):
    path = _written(tmp_path)
    _edit_meta(path, **{field: value})
    with pytest.raises(GazeTableError, match=r"s\.meta\.json: field " + message):
        read_table(path)


def test_sidecar_not_an_object_or_not_utf8(tmp_path):
    path = _written(tmp_path)
    open(meta_path(path), "w").write("[1, 2]")
    with pytest.raises(GazeTableError, match=r"s\.meta\.json: expected a JSON object"):
        read_table(path)
    open(meta_path(path), "wb").write(b'{"fps": "\xff"}')
    with pytest.raises(GazeTableError, match=r"s\.meta\.json: line 1: not UTF-8"):
        read_table(path)
    os.remove(meta_path(path))
    os.mkdir(meta_path(path))         # unreadable: one line naming it, not a traceback
    with pytest.raises(GazeTableError, match=r"s\.meta\.json: cannot open \("):
        read_table(path)


def test_table_not_utf8_or_header_only(tmp_path):
    path = _written(tmp_path)
    raw = open(path, "rb").read().splitlines(keepends=True)
    raw[3] = raw[3].replace(b"participant", b"particip\xe9nt")
    open(path, "wb").write(b"".join(raw))
    with pytest.raises(GazeTableError, match=r"s\.csv: line 4: not UTF-8"):
        read_table(path)
    open(path, "w").write(",".join(COLUMNS) + "\n")
    with pytest.raises(GazeTableError, match=r"s\.csv: no data rows"):
        read_table(path)


@pytest.mark.parametrize("value", ["1.5", "-0.5", "nan"])
def test_confidence_outside_unit_interval_names_line(tmp_path, value):
    path = _written(tmp_path)
    _edit_cell(path, 6, "confidence", value)
    with pytest.raises(GazeTableError, match=rf"s\.csv: line 8, column 'confidence': {value!r} "
                                             rf"outside \[0, 1\]"):
        read_table(path)


def test_time_and_seat_azimuth_checked_against_sidecar(tmp_path):
    t = small_table()  # 4 people, fps 30, seats at 0, pi/2, pi, 3 pi/2
    path = _written(tmp_path, t)
    _edit_cell(path, 9, "time_s", "999")  # frame 2
    with pytest.raises(GazeTableError, match=r"s\.csv: line 11, column 'time_s': expected "
                                             r"0\.0666.* \(frame 2 / fps 30\.0\), found '999'"):
        read_table(path)
    path = _written(tmp_path, t)
    _edit_cell(path, 5, "seat_azimuth_rad", "0.5")  # person 1
    with pytest.raises(GazeTableError, match=r"s\.csv: line 7, column 'seat_azimuth_rad': "
                                             r"expected 1\.5707.*, found '0\.5'"):
        read_table(path)
    # The same direction written as another turn (-pi/2 for 3 pi/2) is the same seat.
    path = _written(tmp_path, t)
    _edit_cell(path, 3, "seat_azimuth_rad", f"{-np.pi / 2:.6f}")
    assert read_table(path).num_people == 4


def test_valid_angle_out_of_range_names_line(tmp_path):
    path = _written(tmp_path)
    _edit_cell(path, 2, "pitch", "4.0")
    with pytest.raises(GazeTableError, match=r"s\.csv: line 4, column 'pitch': 4\.0 .*\[-pi, pi\]"):
        read_table(path)


# -- streaming: blocks, messages naming the line, a memory bound --------------------------------

def _speaking_faces_table(t=40, p=4):
    table = small_table(t=t, p=p)
    rng = np.random.default_rng(1)
    table.valid = rng.random((t, p)) > 0.2
    table.yaw = np.where(table.valid, table.yaw, np.nan)
    table.pitch = np.where(table.valid, table.pitch, np.nan)
    found = rng.random((t, p)) > 0.3
    box = np.stack([rng.uniform(-3, 3, (t, p)), rng.uniform(-1, 1, (t, p)),
                    rng.uniform(0.05, 0.3, (t, p))], -1)
    table.face_box = np.where(found[..., None], box, np.nan)
    table.face_score = np.where(found, rng.random((t, p)), 0.0)
    return table.with_speaking(rng.random((t, p)) > 0.5)


def test_reading_in_blocks_gives_the_same_table(tmp_path, monkeypatch):
    import data_prep.gaze.table as gt

    table = _speaking_faces_table()
    path = _written(tmp_path, table)
    whole = read_table(path)
    monkeypatch.setattr(gt, "BLOCK_ROWS", 7)  # blocks that cut frames in the middle
    blocks = read_table(path)
    for k in ("yaw", "pitch", "valid", "confidence", "face_box", "face_score", "speaking"):
        np.testing.assert_array_equal(getattr(blocks, k), getattr(whole, k))
        assert getattr(blocks, k).dtype == getattr(whole, k).dtype
    np.testing.assert_array_equal(whole.valid, table.valid)
    np.testing.assert_array_equal(whole.speaking, table.speaking)
    np.testing.assert_allclose(whole.yaw[table.valid], table.yaw[table.valid], atol=1e-6)
    # An error in a later block names its line in the file.
    _edit_cell(path, 100, "confidence", "7")
    with pytest.raises(GazeTableError, match=r"s\.csv: line 102, column 'confidence': '7'"):
        read_table(path)


def test_a_quoted_or_spaced_cell_reads_as_the_csv_module_reads_it(tmp_path, monkeypatch):
    path = _written(tmp_path)
    _edit_cell(path, 4, "yaw", '"0.25"')
    _edit_cell(path, 5, "role", " participant ")
    _edit_cell(path, 6, "pitch", " 0.1_5 ")  # a float Python reads and NumPy's parser does not
    back = read_table(path)
    assert back.yaw[1, 0] == 0.25 and back.pitch[1, 2] == 0.15


def test_a_blank_line_is_named_with_the_row_expected_there(tmp_path):
    path = _written(tmp_path)  # 8 frames x 4 people
    lines = open(path).read().splitlines()
    lines.insert(10, "")  # before data row 9 (frame 2, person 1)
    open(path, "w").write("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=r"^.*s\.csv: line 11: blank line where frame 2, "
                                             r"person 1 was expected"):
        read_table(path)


def test_a_missing_row_is_named_where_the_sequence_breaks(tmp_path):
    path = _written(tmp_path)
    lines = open(path).read().splitlines()
    del lines[14]  # data row 13: frame 3, person 1
    open(path, "w").write("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=r"s\.csv: line 15: expected frame 3, person 1 "
                                             r"\(rows sorted by frame then person\), got 3, 2"):
        read_table(path)
    lines = open(_written(tmp_path)).read().splitlines()[:-1]  # the last row (frame 7, person 3)
    open(path, "w").write("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=r"s\.csv: line 32: the table ends after frame 7, "
                                             r"person 2; every frame needs a row per person"):
        read_table(path)


@pytest.mark.parametrize("column", ["yaw", "pitch"])
def test_an_angle_on_an_invalid_row_is_refused(tmp_path, column):
    path = _written(tmp_path)
    _edit_cell(path, 5, "valid", "0")  # the row keeps its angles
    _edit_cell(path, 5, "yaw" if column == "pitch" else "pitch", "nan")
    with pytest.raises(GazeTableError, match=rf"s\.csv: line 7, column '{column}': '[-0-9.]+' on "
                                             r"a row with valid = 0: must be nan"):
        read_table(path)


def test_a_table_above_the_memory_bound_is_refused_naming_the_limit(tmp_path):
    from data_prep.gaze.table import MAX_TABLE_BYTES, table_bytes

    path = _written(tmp_path)  # 32 rows: 25 bytes each
    assert table_bytes(32, False, False) == 800
    with pytest.raises(GazeTableError, match=r"s\.csv: 32 rows would take 0\.00 GiB in memory, "
                                             r"above the limit of 0\.00 GiB \(read_table's "
                                             r"max_bytes"):
        read_table(path, max_bytes=799)
    assert read_table(path, max_bytes=800).num_frames == 8
    assert MAX_TABLE_BYTES // table_bytes(1, True, True) > 30_000_000  # 9 h of 6 people, 30 fps
