"""A lab's own recordings in one command (data_prep.gaze.recordings, import_cli, signs): the
spec, each check on its bad case and its good one, the report against counts made here from the
raw files, the corpus written whole or not at all, and the worked example."""

import csv
import dataclasses
import filecmp
import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from data_prep.gaze import example_recordings, recordings, signs
from data_prep.gaze.importers import import_openface
from data_prep.gaze.recordings import RecordingsError, import_recordings
from data_prep.gaze.rttm import RTTMError, add_rttm
from data_prep.gaze.table import GazeTable, GazeTableError, read_table
from ibc_jax.errors import UserError
from tests.gaze.conftest import small_table

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLE = os.path.join(REPO, "examples", "recordings")


@pytest.fixture
def example(tmp_path):
    """A fresh copy of the worked example's files; returns (directory, spec dict)."""
    d = tmp_path / "rec"
    spec = example_recordings.make_example(str(d))
    return d, spec


def _write_spec(d, spec, name="recordings.json"):
    path = d / name
    path.write_text(json.dumps(spec))
    return str(path)


def _left_over(parent, name):
    """Entries of `parent` that an import into `parent/name` may have left."""
    return sorted(e for e in os.listdir(parent) if e.startswith(name) or e.startswith(f".{name}"))


# -- the worked example ------------------------------------------------------------------------

def test_committed_example_is_the_scripts_output(tmp_path):
    example_recordings.make_example(str(tmp_path / "ex"))
    cmp = filecmp.dircmp(EXAMPLE, tmp_path / "ex")
    files = []

    def walk(c, prefix=""):
        assert not c.left_only and not c.right_only, (c.left_only, c.right_only)
        files.extend(prefix + f for f in c.common_files)
        for sub, cc in c.subdirs.items():
            walk(cc, f"{prefix}{sub}/")

    walk(cmp)
    match, mismatch, errors = filecmp.cmpfiles(EXAMPLE, tmp_path / "ex", files, shallow=False)
    assert not mismatch and not errors and len(match) == 3 * 4 + 3 + 1
    size = sum(os.path.getsize(os.path.join(EXAMPLE, f)) for f in files)
    assert size < 400_000   # a few hundred KB at most


def test_example_imports_and_the_report_matches_the_raw_files(example, tmp_path):
    d, _ = example
    out = tmp_path / "corpus"
    done = import_recordings(str(d / "recordings.json"), str(out))
    names = sorted(f for f in os.listdir(out))
    assert names == ["ex1.csv", "ex1.meta.json", "ex2.csv", "ex2.meta.json", "ex3.csv",
                     "ex3.meta.json", recordings.MANIFEST, recordings.REPORT]
    assert (out / recordings.REPORT).read_text() == done["report"]
    # Coverage of ex2's person 2 (who leaves for 8 s), counted from the raw CSV here: rows with
    # success 1 and confidence >= 0.5, over the session's 750 frames.
    with open(d / "ex2" / "person2.csv") as f:
        rows = [[c.strip() for c in r] for r in csv.reader(f)][1:]
    good = sum(1 for r in rows if r[4] == "1" and float(r[3]) >= 0.5)
    table = read_table(str(out / "ex2.csv"))
    assert table.num_frames == 750 and table.fps == 25.0
    assert table.valid[:, 2].sum() == good
    assert len(rows) == 750 - 8 * 25                 # no rows while away
    assert table.facilitator_type == "moderator"
    assert table.speaking is not None
    np.testing.assert_allclose(table.extra["seat_elevations_rad"], [np.radians(15.0)] * 4)
    report = done["report"]
    assert f"{good / 750:7.1%}" in report.split("ex2: ")[1].split("\n")[4]
    longest = max(len(run) for run in "".join(
        "1" if v else "0" for v in table.valid[:, 2]).split("1"))
    assert longest >= 200 and f"{longest / 25:.2f} s" in report.split("ex2: ")[1]
    # The speech column is the RTTM's: ex2's facilitator is 'SPEAKER_00'.
    with open(d / "ex2.rttm") as f:
        segs = [ln.split() for ln in f if ln.startswith("SPEAKER")]
    fac = np.zeros(750, bool)
    for s in segs:
        if s[7] == "SPEAKER_00":
            on, dur = float(s[3]), float(s[4])
            fac[[f for f in range(750) if on <= f / 25 < on + dur]] = True
    np.testing.assert_array_equal(table.speaking[:, 0], fac)
    # ex1's last diarized segment runs 1.5 s past the video: counted and cut.
    assert "ex1.rttm: 1 of" in report and "run past the session's end" in report
    # Every session's sign check confirms yaw and pitch; the splits warn of single sessions.
    assert report.count("yaw confirmed; pitch confirmed") == 3
    assert "moderator_fold0: trains on 1 session" in report
    manifest = json.loads((out / recordings.MANIFEST).read_text())
    assert [s["name"] for s in manifest["sessions"]] == ["ex1", "ex2", "ex3"]
    assert all(s["sign_check"]["flipped"] is None for s in manifest["sessions"])


# -- the sign check ----------------------------------------------------------------------------

def test_sign_check_geometry_by_hand():
    """Four seats 90° apart at the camera's height: the facilitator (seat 0, az 0) sees seat 1
    (az +90°, image-right of its camera view) at yaw -45° and seat 3 at +45° (L2CS: yaw > 0 =
    image-left). Looking at whoever talks is on target under the documented signs only."""
    t = 400
    table = small_table(t=t, p=4)
    speaking = np.zeros((t, 4), bool)
    speaking[: t // 2, 1] = True
    speaking[t // 2:, 3] = True
    yaw = np.zeros((t, 4))
    yaw[: t // 2, 0], yaw[t // 2:, 0] = -np.pi / 4, np.pi / 4
    valid = np.zeros((t, 4), bool)
    valid[:, 0] = True
    table = dataclasses.replace(table, yaw=yaw, pitch=np.zeros((t, 4)), valid=valid,
                                seat_azimuths_rad=np.radians([0.0, 90.0, 180.0, -90.0]),
                                speaking=speaking)
    c = signs.check_signs(table)
    assert c.observations == t
    assert c.fractions["documented"] == 1.0 and c.fractions["yaw flipped"] == 0.0
    assert c.flipped is None and c.axis("yaw") == "confirmed"
    assert c.axis("pitch") == "undecided" and not c.pitch_visible   # faces at camera height
    flipped = signs.check_signs(dataclasses.replace(table, yaw=-yaw))
    assert flipped.flipped == "yaw flipped" and flipped.axis("yaw") == "flipped"
    # Without speech, mirror-symmetric seats cannot tell: both are on a face.
    blind = signs.check_signs(dataclasses.replace(table, speaking=None))
    assert blind.fractions["documented"] == blind.fractions["yaw flipped"] == 1.0
    assert blind.axis("yaw") == "undecided" and "mirror-symmetric" in blind.describe()


@pytest.mark.parametrize("key, words", [("sign_yaw", "YAW FLIPPED"),
                                        ("sign_pitch", "PITCH FLIPPED")])
def test_flipped_sign_refused_naming_the_fix(example, tmp_path, key, words):
    d, spec = example
    spec["sessions"][1]["gaze"][key] = 1            # the documented is -1 for OpenFace
    out = tmp_path / "corpus"
    with pytest.raises(RecordingsError, match=rf"session 'ex2': sign check.*{words} wins "
                                              rf"clearly.*fix: set \"{key}\": -1 in "
                                              rf"sessions\[1\]\.gaze \(now 1\).*--accept_signs"):
        import_recordings(_write_spec(d, spec), str(out))
    assert not out.exists() and _left_over(tmp_path, "corpus") == []
    # Accepted on request, with the warning in the report; the table keeps the flip.
    done = import_recordings(_write_spec(d, spec), str(out), accept_signs=True)
    assert "IMPORTED DESPITE THE SIGN CHECK" in done["report"]
    ok = import_openface({str(d / f"ex2/person{i}.csv"): i for i in range(4)},
                         np.radians([0.0, 90.0, 175.0, -90.0]), 0, "teacher", fps=25, use="head")
    axis = "yaw" if key == "sign_yaw" else "pitch"
    got = getattr(read_table(str(out / "ex2.csv")), axis)
    np.testing.assert_allclose(got[ok.valid], -getattr(ok, axis)[ok.valid], atol=1e-6)


# -- RTTM checks -------------------------------------------------------------------------------

def test_foreign_rttm_refused_and_file_id_override(example, tmp_path):
    d, spec = example
    spec["sessions"][0]["rttm"], spec["sessions"][1]["rttm"] = (spec["sessions"][1]["rttm"],
                                                                spec["sessions"][0]["rttm"])
    with pytest.raises(RecordingsError, match=r"ex2\.rttm: holds file id\(s\) \['ex2'\] — that "
                                              r"is session 'ex2''s id.*given for session 'ex1'.*"
                                              r"expects file id 'ex1'.*\"file_id\": \"ex2\" in "
                                              r"sessions\[0\]\.rttm"):
        import_recordings(_write_spec(d, spec), str(tmp_path / "c"))
    assert _left_over(tmp_path, "c") == []
    # A session's own RTTM under another id is accepted once the spec names that id.
    spec = example_recordings.make_example(str(d))
    text = (d / "ex3.rttm").read_text().replace("SPEAKER ex3 ", "SPEAKER meeting_0412 ")
    (d / "ex3.rttm").write_text(text)
    with pytest.raises(RecordingsError, match=r"holds file id\(s\) \['meeting_0412'\]; it was "
                                              r"given for session 'ex3'"):
        import_recordings(_write_spec(d, spec), str(tmp_path / "c"))
    spec["sessions"][2]["rttm"]["file_id"] = "meeting_0412"
    done = import_recordings(_write_spec(d, spec), str(tmp_path / "c"))
    assert read_table(str(tmp_path / "c" / "ex3.csv")).speaking.any()
    assert "file id 'meeting_0412'" in done["report"]


def test_rttm_past_the_end_warned_and_outside_refused(tmp_path):
    table = dataclasses.replace(small_table(t=75, p=3), fps=25.0)       # 3 s
    path = tmp_path / "d.rttm"
    path.write_text("SPEAKER d 1 0.5 1.0 <NA> <NA> a <NA> <NA>\n"
                    "SPEAKER d 1 2.5 2.0 <NA> <NA> b <NA> <NA>\n"        # ends past 3 s
                    "SPEAKER d 1 7.0 1.0 <NA> <NA> a <NA> <NA>\n")       # starts past it
    with pytest.warns(UserWarning, match=r"2 of 3 segments run past the session's end.*1 end "
                                         r"past it, 1 start past it"):
        t = add_rttm(table, str(path), {"a": 0, "b": 2})
    frames = np.arange(75) / 25
    np.testing.assert_array_equal(t.speaking[:, 0], (frames >= 0.5) & (frames < 1.5))
    np.testing.assert_array_equal(t.speaking[:, 2], frames >= 2.5)
    path.write_text("SPEAKER d 1 100.0 5.0 <NA> <NA> a <NA> <NA>\n")
    with pytest.raises(RTTMError, match=r"d\.rttm: none of its segments overlaps the session "
                                        r"\(1 segment\(s\) from 100\.00 to 105\.00 s on a 3\.00 s"):
        add_rttm(table, str(path), {"a": 0})
    path.write_text(";; nothing\n")
    with pytest.raises(RTTMError, match=r"no SPEAKER segment; the speech cue would be all zeros"):
        add_rttm(table, str(path), {"a": 0})


def test_rttm_outside_the_session_refused_by_the_import(example, tmp_path):
    d, spec = example
    lines = (d / "ex3.rttm").read_text().splitlines()
    shifted = [" ".join(f if i != 3 else f"{float(f) + 100:.2f}"
                        for i, f in enumerate(ln.split())) if ln.startswith("SPEAKER") else ln
               for ln in lines]
    (d / "ex3.rttm").write_text("\n".join(shifted) + "\n")
    with pytest.raises(RTTMError, match=r"ex3\.rttm: none of its segments for file id 'ex3' "
                                        r"overlaps the session"):
        import_recordings(str(d / "recordings.json"), str(tmp_path / "c"))
    assert _left_over(tmp_path, "c") == []


# -- duplicates --------------------------------------------------------------------------------

def test_duplicate_sessions_refused(example, tmp_path):
    d, spec = example
    twice = json.loads(json.dumps(spec))
    twice["sessions"].append({**spec["sessions"][0], "name": "ex4"})
    with pytest.raises(RecordingsError, match=r"sessions\[3\]\.gaze\.files\[0\]: .*ex1/person0"
                                              r"\.csv is also .*sessions\[0\]\.gaze\.files\[0\]"):
        import_recordings(_write_spec(d, twice), str(tmp_path / "c"))
    # The same bytes under other names.
    shutil.copytree(d / "ex1", d / "ex4")
    shutil.copy(d / "ex1.rttm", d / "ex4.rttm")
    copy = json.loads(json.dumps(spec))
    copy["sessions"].append({**spec["sessions"][0], "name": "ex4", "gaze": {
        "files": [f"ex4/person{i}.csv" for i in range(4)]}, "rttm": {
        **spec["sessions"][0]["rttm"], "file": "ex4.rttm"}})
    with pytest.raises(RecordingsError, match=r"ex4/person0\.csv has the same content as "
                                              r".*ex1/person0\.csv"):
        import_recordings(_write_spec(d, copy), str(tmp_path / "c"))
    # A second cut of ex1 (its frames 201-750, renumbered from 1): other bytes, same gaze.
    for i in range(4):
        with open(d / "ex1" / f"person{i}.csv") as f:
            rows = f.read().splitlines()
        cut = [rows[0]] + [", ".join([str(int(r.split(",")[0]) - 200)] + r.split(",")[1:])
                           for r in rows[1:] if int(r.split(",")[0]) > 200]
        (d / "ex4" / f"person{i}.csv").write_text("\n".join(cut) + "\n")
    copy["sessions"][3].pop("rttm")
    with pytest.raises(RecordingsError, match=r"sessions 'ex1' and 'ex4' overlap: frames "
                                              r"(\d+)-\d+ of 'ex1' and .* hold the same "
                                              r"facilitator gaze"):
        import_recordings(_write_spec(d, copy), str(tmp_path / "c"))
    same_name = json.loads(json.dumps(spec))
    same_name["sessions"][2]["name"] = "ex1"
    with pytest.raises(RecordingsError, match=r"sessions\[2\]\.name 'ex1' is also sessions\[0\]"):
        import_recordings(_write_spec(d, same_name), str(tmp_path / "c"))
    assert _left_over(tmp_path, "c") == []


def test_overlap_check_finds_a_shifted_copy():
    rng = np.random.default_rng(0)
    yaw = np.cumsum(rng.normal(0, 0.01, (300, 3)), 0)
    a = dataclasses.replace(small_table(t=300, p=3), yaw=yaw, name="a")
    b = dataclasses.replace(a, yaw=np.concatenate([rng.normal(0, 0.1, (40, 3)), yaw[:200]]),
                            pitch=np.concatenate([np.zeros((40, 3)), a.pitch[:200]]),
                            valid=np.ones((240, 3), bool), confidence=np.ones((240, 3)),
                            name="b")
    with pytest.raises(RecordingsError, match=r"'a' and 'b' overlap: frames 0-49 of 'a' and "
                                              r"40-89 of 'b'"):
        recordings.check_overlaps([a, b])
    recordings.check_overlaps([a, dataclasses.replace(b, yaw=b.yaw + 0.01)])   # none


# -- labels ------------------------------------------------------------------------------------

def test_a_labs_label_travels_table_episodes_splits_shards(example, tmp_path):
    from data_prep.gaze.splits import make_splits, single_session_folds
    from data_prep.gaze.tfds import ShardConfig, build, cells, load_split
    from data_prep.gaze.windows import make_episodes

    d, spec = example
    spec["defaults"]["label"] = "moderator"
    spec["sessions"][2]["label"] = "robot_2"
    corpus = tmp_path / "corpus"
    done = import_recordings(_write_spec(d, spec), str(corpus))
    assert "splits (kfold, k=2): none: label 'robot_2': 1 session(s)" in done["report"]
    tables = {n: read_table(str(corpus / f"{n}.csv")) for n in ("ex1", "ex2", "ex3")}
    assert [t.facilitator_type for t in tables.values()] == ["moderator", "moderator", "robot_2"]
    eps, _ = make_episodes(tables["ex1"], require_participants=False)
    assert set(eps.facilitator_type) == {"moderator"}
    sessions = [(n, t.num_people, t.facilitator_type) for n, t in tables.items()]
    with pytest.raises(UserError, match=r"label 'robot_2': 1 session\(s\) \['ex3'\] cannot make "
                                        r"2 folds.*at least 2 sessions"):
        make_splits(sessions, "kfold", k=2)
    with pytest.raises(UserError, match=r"paper_2fold is the paper's.*\['moderator', 'robot_2'\]"
                                        r".*use the kfold scheme"):
        make_splits(sessions, "paper_2fold")
    os.remove(corpus / "ex3.csv")
    os.remove(corpus / "ex3.meta.json")
    splits = make_splits(sessions[:2], "kfold", k=2)
    assert sorted(splits) == [("moderator", 0), ("moderator", 1)]
    assert len(single_session_folds(splits)) == 2
    builder = build(str(tmp_path / "tfds"), str(corpus),
                    ShardConfig(name="own_kfold2", scheme="kfold", k=2, stride=25,
                                require_participants=False))
    assert cells(builder) == [("moderator", 0), ("moderator", 1)]
    assert set(builder.info.splits) == {f"moderator_fold{f}_{p}" for f in (0, 1)
                                        for p in ("train", "test")}
    back = load_split(builder, "moderator_fold0_test")
    assert set(back.facilitator_type) == {"moderator"} and back.fps == 25.0
    (name,) = set(back.session)
    want, _ = make_episodes(tables[name], stride=25, require_participants=False)
    np.testing.assert_array_equal(np.sort(back.start), want.start)


def test_single_session_folds_named():
    from data_prep.gaze.splits import single_session_folds

    got = single_session_folds({("moderator", 0): (["a"], ["b", "c"]),
                                ("moderator", 1): (["b", "c"], ["a"]),
                                ("robot", 0): (["x", "y"], ["z", "w"])})
    assert len(got) == 2
    assert got[0].startswith("moderator_fold0: trains on 1 session (a)")
    assert got[1].startswith("moderator_fold1: is tested on 1 session (a)")


@pytest.mark.parametrize("label", ["Moderator", "robot 1", "1st", "", "facilitator-a"])
def test_label_must_be_an_identifier(label):
    with pytest.raises(GazeTableError, match="lower-case letters, digits and underscores.*TFDS "
                                             "splits '<label>_fold<f>_<train|test>'"):
        dataclasses.replace(small_table(), facilitator_type=label).validate()
    assert isinstance(dataclasses.replace(small_table(), facilitator_type="robot").validate(),
                      GazeTable)


# -- importer hints, spec errors, the CLI ----------------------------------------------------

def test_gaze_on_a_head_pose_file_names_use_head(example):
    d, _ = example
    with pytest.raises(UserError, match=r"person0\.csv: line 1: missing column\(s\).*"
                                        r"gaze_angle_x.*use='head' reads them"):
        import_openface({str(d / "ex1" / "person0.csv"): 0}, [0, 1, 2, 3], 0, "teacher")


@pytest.mark.parametrize("edit, match", [
    (lambda s: s["sessions"][0].update(colour="red"),
     r"sessions\[0\]: unknown key\(s\) \['colour'\]"),
    (lambda s: s["defaults"].update(label="Moderator"),
     r"sessions\[0\]: label must be lower-case letters.*TFDS splits.*'Moderator'"),
    (lambda s: s["sessions"][1]["gaze"].update(files=["ex2/nope.csv"]),
     r"sessions\[1\]\.gaze\.files\[0\]\.file: file 'ex2/nope\.csv' not found"),
    (lambda s: s["sessions"][0].update(seat_azimuths_deg=[0, 90, "east", 270]),
     r"sessions\[0\]\.seat_azimuths_deg must be a list of finite numbers"),
    (lambda s: s["sessions"][0].update(name="s01_teacher_6p"),
     r"sessions\[0\]\.name must be a name other than the simulated default corpus'"),
    (lambda s: s["sessions"][0]["gaze"].update(sign_yaw=2),
     r"sessions\[0\]\.gaze\.sign_yaw must be 1 or -1, got 2"),
    (lambda s: s["sessions"][0]["rttm"]["speakers"].update(spk_a=7),
     r"sessions\[0\]\.rttm\.speakers\['spk_a'\] = 7 is not a seat index in \[0, 4\)"),
])
def test_spec_errors_name_the_field(example, tmp_path, edit, match):
    d, spec = example
    edit(spec)
    with pytest.raises(RecordingsError, match=match):
        import_recordings(_write_spec(d, spec), str(tmp_path / "c"))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "data_prep.gaze.import_cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_cli_one_line_errors_and_nothing_written(example, tmp_path):
    d, spec = example
    out = tmp_path / "corpus"
    (d / "broken.json").write_text('{"sessions": [\n  {"name": "a",}\n]}')
    flipped = json.loads(json.dumps(spec))
    flipped["sessions"][0]["gaze"]["sign_yaw"] = 1
    cases = {"broken.json": r"broken\.json: line 2, column 16: invalid JSON",
             _write_spec(d, flipped, "flipped.json"): r"session 'ex1': sign check.*YAW FLIPPED"}
    for spec_path, match in cases.items():
        r = _cli(f"--spec={d / spec_path}", f"--out={out}")
        assert r.returncode == 2, r.stderr[-2000:]
        assert "Traceback" not in r.stderr and r.stdout == ""
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ")
        assert re.search(match, lines[0]), lines[0]
        assert not out.exists() and _left_over(tmp_path, "corpus") == []
    r = _cli(f"--spec={d / 'recordings.json'}", f"--out={out}")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "wrote 3 gaze tables" in r.stdout and "--config.task.labels=moderator" in r.stdout
    before = (out / "ex1.csv").read_bytes()
    # A second import needs --overwrite; a failing one leaves the corpus as it was.
    r = _cli(f"--spec={d / 'recordings.json'}", f"--out={out}")
    assert r.returncode == 2 and "pass --overwrite" in r.stderr
    r = _cli(f"--spec={d / 'flipped.json'}", f"--out={out}", "--overwrite")
    assert r.returncode == 2 and (out / "ex1.csv").read_bytes() == before
    r = _cli(f"--spec={d / 'flipped.json'}", f"--out={out}", "--overwrite", "--accept_signs")
    assert r.returncode == 0 and (out / "ex1.csv").read_bytes() != before
    assert _left_over(tmp_path, "corpus") == ["corpus"]
    # A directory this import did not write is never replaced.
    r = _cli(f"--spec={d / 'recordings.json'}", f"--out={d}", "--overwrite")
    assert r.returncode == 2 and "holds files this import did not write" in r.stderr
    assert (d / "recordings.json").exists()


# -- the other input formats -------------------------------------------------------------------

def test_l2cs_rows_and_a_video_table_import_as_the_openface_files_do(example, tmp_path):
    """ex1 written as L2CS rows (0-based frames, one face id per person, the table's angles)
    and as a gaze table (as `make video-gaze` writes one) imports to the same gaze."""
    from data_prep.gaze.table import write_table

    d, spec = example
    ref_dir = tmp_path / "ref"
    import_recordings(str(d / "recordings.json"), str(ref_dir))
    ref = read_table(str(ref_dir / "ex1.csv"))
    lines = ["frame,face_id,x_min,y_min,x_max,y_max,pitch,yaw,confidence"]
    for f, p in zip(*np.nonzero(ref.valid), strict=True):
        lines.append(f"{f},{10 + p},0,0,5,5,{ref.pitch[f, p]:.6f},{ref.yaw[f, p]:.6f},"
                     f"{ref.confidence[f, p]:.4f}")
    (d / "ex1_l2cs.csv").write_text("\n".join(lines) + "\n")
    video = dataclasses.replace(ref, name="v", source="video", extra={
        "seat_elevations_rad": [float(np.radians(15.0))] * 4}, facilitator_type="teacher")
    write_table(dataclasses.replace(video, speaking=None), str(d / "video.csv"))
    s1 = spec["sessions"][0]
    l2cs = {**s1, "num_frames": 750, "gaze": {
        "format": "l2cs", "file": "ex1_l2cs.csv",
        "face_to_person": {str(10 + p): p for p in range(4)}}}
    table = {"name": "ex1", "gaze": {"format": "table", "file": "video.csv"}, "label": "robot",
             "rttm": s1["rttm"]}
    for session in (l2cs, table):
        one = {"defaults": {"fps": 25, "label": "teacher"} if session is l2cs else {},
               "sessions": [session]}
        out = tmp_path / f"c_{session['gaze']['format']}"
        done = import_recordings(_write_spec(d, one, f"{session['gaze']['format']}.json"),
                                 str(out))
        got = read_table(str(out / "ex1.csv"))
        np.testing.assert_array_equal(got.valid, ref.valid)
        np.testing.assert_allclose(got.yaw[ref.valid], ref.yaw[ref.valid], atol=2e-6)
        np.testing.assert_allclose(got.pitch[ref.valid], ref.pitch[ref.valid], atol=2e-6)
        np.testing.assert_array_equal(got.speaking, ref.speaking)
        assert "yaw confirmed" in done["report"]
    assert got.facilitator_type == "robot"                         # the spec's label wins
    assert "pitch confirmed" in done["report"]                     # elevations from the sidecar
    # The table's own seats and rate are checked against the spec's, when given.
    table["fps"] = 30
    with pytest.raises(RecordingsError, match=r"sessions\[0\]\.fps = 30 but the table .*video"
                                              r"\.csv has 25\.0"):
        import_recordings(_write_spec(d, {"sessions": [table]}), str(tmp_path / "c3"))


def test_video_pipeline_takes_a_labs_label():
    from data_prep.video import pipeline

    cfg = pipeline.PipelineConfig(video="v.mp4", out="o.csv", facilitator_type="robot")
    pipeline._check_facilitator_type("robot", cfg)   # the seats example of docs/video.md
    with pytest.raises(UserError, match=r"facilitator type \(--facilitator_type\) must be "
                                        r"lower-case letters.*'Robot'"):
        pipeline._check_facilitator_type("Robot", cfg)


def test_without_rttm_the_report_says_what_it_could_not_check(example, tmp_path):
    d, spec = example
    for s in spec["sessions"]:
        s.pop("rttm")
    spec["defaults"].pop("seat_elevations_deg")
    done = import_recordings(_write_spec(d, spec), str(tmp_path / "c"))
    report = done["report"]
    assert report.count("could not confirm yaw (no RTTM") == 3
    assert report.count("could not confirm pitch (no seat elevations") == 3
    assert "looks at a face" in report and "no RTTM (speech unknown)" in report
    assert "no session has speech activity (no RTTM): train with --config.task.designs=paper" \
        in report
    assert read_table(str(tmp_path / "c" / "ex1.csv")).speaking is None
    from data_prep.gaze.import_cli import run_command
    assert run_command("c", ["moderator"], 2, speech=False).endswith(
        "--config.task.designs=paper")
