import numpy as np
import pytest

from data_prep.gaze.importers import EstimatorFileError, import_l2cs, import_openface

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


OF_HEAD = "frame, face_id, timestamp, confidence, success, gaze_angle_x, gaze_angle_y\n"
L2CS_HEAD = "frame,face_id,x_min,y_min,x_max,y_max,pitch,yaw\n"


def test_openface_duplicate_frame_raises(tmp_path):
    a = write(tmp_path / "dup.csv", OF_HEAD + "1, 0, 0.0, 0.9, 1, 0.1, 0.2\n"
                                              "2, 0, 0.033, 0.9, 1, 0.1, 0.2\n"
                                              "\n"
                                              "2, 0, 0.033, 0.9, 1, 0.4, 0.2\n")
    # The blank line is skipped but counted: the second row of frame 2 is on line 5.
    with pytest.raises(EstimatorFileError, match=r"dup\.csv: line 5, column 'frame' \(column 1\): "
                                                 r"second row for frame 2 \(first on line 3\)"):
        import_openface({a: 0}, AZ, 0, "teacher")


def test_openface_several_faces_need_face_id(tmp_path):
    a = write(tmp_path / "two.csv", OF_HEAD + "1, 0, 0.0, 0.9, 1, 0.1, 0.2\n"
                                              "1, 3, 0.0, 0.9, 1, -0.4, 0.3\n"
                                              "2, 3, 0.033, 0.9, 1, -0.5, 0.1\n")
    with pytest.raises(EstimatorFileError, match=r"two\.csv: column 'face_id': 2 faces \[0, 3\]"
                                                 r".*face_id="):
        import_openface({a: 0}, AZ, 0, "teacher")
    t = import_openface({a: 1}, AZ, 0, "teacher", face_id=3)
    assert t.valid[:, 1].tolist() == [True, True] and not t.valid[:, [0, 2, 3]].any()
    np.testing.assert_allclose(t.yaw[:, 1], [0.4, 0.5])
    t = import_openface({a: 1}, AZ, 0, "teacher", face_id={a: 0})  # face 0: frame 1 only
    assert t.valid[:, 1].tolist() == [True] and t.yaw[0, 1] == -0.1
    with pytest.raises(EstimatorFileError, match=r"two\.csv: column 'face_id': no row for face 7 "
                                                 r"\(faces in the file: \[0, 3\]\)"):
        import_openface({a: 1}, AZ, 0, "teacher", face_id=7)


def test_openface_eye_vectors_without_angle_columns(tmp_path):
    """OpenFace's GazeAnalyser: angle_x = atan2(g.x, -g.z), angle_y = atan2(g.y, -g.z) of the
    mean of the two eye vectors. A direction built from known angles (0.3, -0.2) comes back as
    yaw = -0.3, pitch = 0.2 (the default signs, as for the angle columns)."""
    ax, ay = 0.3, -0.2
    d = np.array([np.tan(ax), np.tan(ay), -1.0])
    d /= np.linalg.norm(d)
    e = np.array([0.05, -0.02, 0.01])  # eyes differ symmetrically; their mean is d
    g0, g1 = d + e, d - e
    cols = ", ".join(f"gaze_{i}_{c}" for i in (0, 1) for c in "xyz")
    au = ", ".join(f"AU{i:02d}_r" for i in range(1, 200))  # a wide real-looking header
    head = f"frame, face_id, timestamp, confidence, success, {cols}, pose_Rx, pose_Ry, {au}\n"
    vals = ", ".join(f"{v:.9f}" for v in (*g0, *g1))
    tail = ", ".join("0" for _ in range(199))
    a = write(tmp_path / "vec.csv", head + f"1, 0, 0.0, 0.95, 1, {vals}, 0.0, 0.0, {tail}\n")
    t = import_openface({a: 2}, AZ, 0, "teacher")
    np.testing.assert_allclose([t.yaw[0, 2], t.pitch[0, 2]], [-ax, -ay], atol=1e-7)
    # Neither the angle columns nor the vectors: the message lists what is missing, not the
    # whole header.
    b = write(tmp_path / "none.csv", f"frame, face_id, confidence, success, {au}\n"
                                     f"1, 0, 0.9, 1, {tail}\n")
    with pytest.raises(EstimatorFileError, match=r"none\.csv: line 1: missing column") as err:
        import_openface({b: 0}, AZ, 0, "teacher")
    assert "gaze_angle_x" in str(err.value) and "gaze_0_x" in str(err.value)
    assert "AU05_r" not in str(err.value) and len(str(err.value)) < 300


def test_undecodable_and_header_only_files(tmp_path):
    raw = (L2CS_HEAD + "0,1,0,0,5,5,0.1,0.2\n").encode() + b"1,1,0,0,5,5,0.1,\xff0.2\n"
    (tmp_path / "bin.csv").write_bytes(raw)
    with pytest.raises(EstimatorFileError, match=r"bin\.csv: line 3: not UTF-8 text"):
        import_l2cs(str(tmp_path / "bin.csv"), {1: 0}, AZ, 0, "teacher")
    (tmp_path / "ofbin.csv").write_bytes(OF_HEAD.encode() + b"1, 0, 0.0, \xe90.9, 1, 0.1, 0.2\n")
    with pytest.raises(EstimatorFileError, match=r"ofbin\.csv: line 2: not UTF-8 text"):
        import_openface({str(tmp_path / "ofbin.csv"): 0}, AZ, 0, "teacher")
    empty = write(tmp_path / "h.csv", L2CS_HEAD)
    with pytest.raises(EstimatorFileError, match=r"h\.csv: no data rows.*num_frames"):
        import_l2cs(empty, {1: 0}, AZ, 0, "teacher")
    t = import_l2cs(empty, {1: 0}, AZ, 0, "teacher", num_frames=5)  # no detections: all invalid
    assert t.yaw.shape == (5, 4) and not t.valid.any()
    of_empty = write(tmp_path / "oh.csv", OF_HEAD)
    with pytest.raises(EstimatorFileError, match=r"oh\.csv: no data rows.*num_frames"):
        import_openface({of_empty: 0}, AZ, 0, "teacher")


def test_frame_index_typo_is_refused(tmp_path):
    rows = "".join(f"{i},1,0,0,5,5,0.1,0.2\n" for i in range(9))
    path = write(tmp_path / "typo.csv", L2CS_HEAD + rows + "5000000,1,0,0,5,5,0.1,0.2\n")
    with pytest.raises(EstimatorFileError, match=r"typo\.csv: line 11, column 'frame' \(column 1\): "
                                                 r"5000000 "
                                                 r".*10 distinct frames.*num_frames"):
        import_l2cs(path, {1: 0}, AZ, 0, "teacher")
    path = write(tmp_path / "e12.csv", L2CS_HEAD + rows + "1e12,1,0,0,5,5,0.1,0.2\n")
    with pytest.raises(EstimatorFileError, match=r"e12\.csv: line 11, column 'frame'.*: 1e\+?12"):
        import_l2cs(path, {1: 0}, AZ, 0, "teacher")
    # A long gap is fine when num_frames says the session is that long.
    path = write(tmp_path / "gap.csv", L2CS_HEAD + rows + "3000,1,0,0,5,5,0.1,0.2\n")
    t = import_l2cs(path, {1: 0}, AZ, 0, "teacher", num_frames=3001)
    assert t.num_frames == 3001 and t.valid[:, 0].sum() == 10
    with pytest.raises(EstimatorFileError, match=r"gap\.csv: line 11, column 'frame'"):
        import_l2cs(path, {1: 0}, AZ, 0, "teacher")


def test_confidence_outside_unit_interval_is_refused(tmp_path):
    for value in ("1.5", "-0.5"):
        path = write(tmp_path / "c.csv", L2CS_HEAD.strip() + ",confidence\n"
                                         "0,1,0,0,5,5,0.1,0.2,0.9\n"
                                         f"1,1,0,0,5,5,0.1,0.2,{value}\n")
        with pytest.raises(EstimatorFileError, match=rf"c\.csv: line 3, column 'confidence'.*"
                                                     rf"{value}.*\[0, 1\]"):
            import_l2cs(path, {1: 0}, AZ, 0, "teacher")
        a = write(tmp_path / "oc.csv", OF_HEAD + f"1, 0, 0.0, {value}, 1, 0.1, 0.2\n")
        with pytest.raises(EstimatorFileError, match=r"oc\.csv: line 2, column 'confidence'"):
            import_openface({a: 0}, AZ, 0, "teacher")
