import numpy as np
import pytest

from data_prep.gaze_table import (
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
    from data_prep.episodes import make_episodes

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
