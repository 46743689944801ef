"""Optional face columns of the gaze table (written by the video pipeline): round trip, validation."""
import numpy as np
import pytest

from data_prep.gaze.table import COLUMNS, GazeTableError, read_table, write_table


# ------------------------------------------------------------------ optional face columns
def _with_faces(t=6, p=3):
    from tests.gaze.conftest import small_table

    table = small_table(t=t, p=p)
    rng = np.random.default_rng(0)
    box = np.stack([rng.uniform(-3, 3, (t, p)), rng.uniform(-0.5, 0.5, (t, p)),
                    rng.uniform(0.05, 0.4, (t, p))], -1)
    score = rng.uniform(0.5, 1.0, (t, p))
    box[2, 1] = np.nan
    score[2, 1] = 0.0
    table.face_box, table.face_score = box, score
    return table


def test_face_columns_round_trip(tmp_path):
    from data_prep.gaze.table import FACE_COLUMNS

    table = _with_faces()
    path = str(tmp_path / "f.csv")
    write_table(table, path)
    assert open(path).readline().strip().split(",") == list(COLUMNS + FACE_COLUMNS)
    back = read_table(path)
    np.testing.assert_allclose(back.face_box, table.face_box, atol=1e-6)
    np.testing.assert_allclose(back.face_score, table.face_score, atol=1e-4)
    assert np.isnan(back.face_box[2, 1]).all() and back.face_score[2, 1] == 0
    # A table without them reads back with None (the format stays as it was).
    table.face_box = table.face_score = None
    write_table(table, path)
    assert read_table(path).face_box is None


@pytest.mark.parametrize("col, value, match", [
    ("face_size_rad", "-0.1", r"face_size_rad = -0.1 \(line 5\): must be in"),
    ("face_elevation_rad", "2.0", r"face_elevation_rad = 2.0 \(line 5\)"),
    ("face_score", "1.5", r"face_score = 1.5 outside \[0, 1\] \(line 5\)"),
    ("face_azimuth_rad", "nan", r"face_elevation_rad = .* \(line 5\).*nan, like face_azimuth"),
])
def test_face_columns_are_validated(tmp_path, col, value, match):
    from data_prep.gaze.table import FACE_COLUMNS

    path = str(tmp_path / "f.csv")
    write_table(_with_faces(), path)
    lines = open(path).read().splitlines()
    cells = lines[4].split(",")  # frame 1, person 0
    cells[(COLUMNS + FACE_COLUMNS).index(col)] = value
    lines[4] = ",".join(cells)
    open(path, "w").write("\n".join(lines) + "\n")
    with pytest.raises(GazeTableError, match=match):
        read_table(path)
