"""Gaze-table CSV / meta writer: format, atomicity, validation."""
import math

import numpy as np
import pytest

from data_prep.video import gaze_table_io as gio


def test_round_trip_and_names(tmp_path):
    p = tmp_path / "g.csv"
    lines = [gio.format_row(0, 0.0, 0, "facilitator", -1.5, 0.25, -0.125, 1, 0.75),
             gio.format_row(0, 0.0, 1, "participant", 1.5, math.nan, math.nan, 0, 0.0)]
    gio.write_lines(p, lines)
    assert p.read_text().splitlines()[0] == (
        "frame,time_s,person,role,seat_azimuth_rad,yaw,pitch,valid,confidence")
    t = gio.read_gaze_table(p)
    np.testing.assert_array_equal(t["person"], [0, 1])
    assert t["yaw"][0] == 0.25 and t["pitch"][0] == -0.125 and np.isnan(t["yaw"][1])
    np.testing.assert_array_equal(t["valid"], [1, 0])
    assert list(t["role"]) == ["facilitator", "participant"]
    assert gio.meta_path(p) == tmp_path / "g.meta.json"
    assert [q.name for q in tmp_path.iterdir()] == ["g.csv"]  # no temp files left behind


def test_bad_role_and_meta(tmp_path):
    with pytest.raises(ValueError, match="role.*'robot'"):
        gio.format_row(0, 0.0, 0, "robot", 0, 0, 0, 1, 1)
    with pytest.raises(ValueError, match=r"missing fields \['source'\]"):
        gio.write_meta(tmp_path / "g.csv", {"fps": 30, "num_people": 2, "facilitator_type": "x",
                                            "facilitator_person": 0, "seat_azimuths_rad": [0, 1]})
    assert not (tmp_path / "g.meta.json").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,person\n1,2\n")
    with pytest.raises(ValueError, match="bad.csv.*columns"):
        gio.read_gaze_table(bad)
