import numpy as np
import pytest

from data_prep.importers import EstimatorFileError, import_l2cs, import_openface

AZ = [0.0, 1.57, 3.14, -1.57]


def write(path, text):
    path.write_text(text)
    return str(path)


def test_l2cs_rows(tmp_path):
    path = write(tmp_path / "l2cs.csv",
                 "frame,face_id,x_min,y_min,x_max,y_max,pitch,yaw\n"
                 "0,7,10,10,50,50,0.1,-0.2\n"
                 "0,3,60,10,90,50,-0.3,0.4\n"
                 "2,7,10,10,50,50,0.2,-0.1\n")
    t = import_l2cs(path, {7: 0, 3: 2}, AZ, 0, "teacher", num_frames=3)
    assert t.yaw.shape == (3, 4)
    assert t.valid.tolist() == [[True, False, True, False], [False] * 4,
                                [True, False, False, False]]
    assert (t.yaw[0, 0], t.pitch[0, 0], t.yaw[0, 2], t.pitch[2, 0]) == (-0.2, 0.1, 0.4, 0.2)


def test_l2cs_degrees(tmp_path):
    path = write(tmp_path / "l.csv", "frame,face_id,x_min,y_min,x_max,y_max,pitch,yaw\n"
                                     "0,1,0,0,5,5,90,-45\n")
    t = import_l2cs(path, {1: 1}, AZ, 0, "musician", degrees=True)
    np.testing.assert_allclose([t.pitch[0, 1], t.yaw[0, 1]], [np.pi / 2, -np.pi / 4])


def test_l2cs_errors_name_file_line_column(tmp_path):
    path = write(tmp_path / "bad.csv", "frame,face_id,x_min,y_min,x_max,y_max,pitch,yaw\n"
                                       "0,1,0,0,5,5,0.1,0.2\n"
                                       "1,1,0,0,5,5,oops,0.2\n")
    with pytest.raises(EstimatorFileError, match=r"bad\.csv: line 3, column 'pitch' \(column 7\)"):
        import_l2cs(path, {1: 0}, AZ, 0, "teacher")
    path = write(tmp_path / "nocol.csv", "frame,face_id,pitch\n0,1,0.1\n")
    with pytest.raises(EstimatorFileError, match=r"nocol\.csv: line 1: missing column"):
        import_l2cs(path, {1: 0}, AZ, 0, "teacher")
    path = write(tmp_path / "face.csv", "frame,face_id,x_min,y_min,x_max,y_max,pitch,yaw\n"
                                        "0,1,0,0,5,5,0.1,0.2\n0,9,0,0,5,5,0.1,0.2\n")
    with pytest.raises(EstimatorFileError, match=r"face\.csv: line 3, column 'face_id'"):
        import_l2cs(path, {1: 0}, AZ, 0, "teacher")


def test_openface(tmp_path):
    head = "frame, face_id, timestamp, confidence, success, gaze_angle_x, gaze_angle_y, " \
           "pose_Rx, pose_Ry\n"
    a = write(tmp_path / "p0.csv", head + "1, 0, 0.0, 0.98, 1, 0.1, 0.2, 0.3, 0.4\n"
                                          "2, 0, 0.033, 0.2, 1, 0.1, 0.2, 0.3, 0.4\n")
    b = write(tmp_path / "p1.csv", head + "2, 0, 0.033, 0.9, 1, -0.5, 0.1, 0.0, 0.2\n")
    t = import_openface({a: 0, b: 3}, AZ, 0, "teacher")
    assert t.valid.tolist() == [[True, False, False, False], [False, False, False, True]]
    np.testing.assert_allclose([t.yaw[0, 0], t.pitch[0, 0], t.yaw[1, 3]], [-0.1, -0.2, 0.5])
    h = import_openface({a: 0}, AZ, 0, "teacher", use="head", min_confidence=0.1)
    np.testing.assert_allclose([h.yaw[1, 0], h.pitch[1, 0]], [-0.4, -0.3])


def test_openface_error(tmp_path):
    head = "frame, confidence, success, gaze_angle_x, gaze_angle_y\n"
    a = write(tmp_path / "of.csv", head + "1, 0.9, 1, 0.1, 0.2\n2, 0.9, 1, 0.1\n")
    with pytest.raises(EstimatorFileError, match=r"of\.csv: line 3: 4 cells"):
        import_openface({a: 0}, AZ, 0, "teacher")
