"""End-to-end: synthetic 360° video -> gaze table (CLI + in-process), resume, no-weights mode.

The output is a `data_prep.gaze.table` table (face-relative L2CS angles), read back with
`gaze_table.read_table` (which validates it)."""
import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest

from data_prep.gaze import table as gt
from data_prep.gaze.windows import make_episodes
from data_prep.video import decode, l2cs, parts, pipeline
from data_prep.video import equirect as eq
from tests.data_prep import synth
from tests.data_prep.torch_fixtures import random_l2cs_state_dict, write_torch_zip

W, H = 512, 256
AZ = [-120.0, 0.0, 120.0]
EL = [0.0, 10.0, -5.0]
N_FRAMES = 10
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    frames = [synth.frame_with_faces(W, H, AZ, EL, seed=i) for i in range(N_FRAMES)]
    video = d / "session.avi"
    synth.write_video(video, frames, fps=10.0)
    # Second video: the face at seat 2 is absent in frames 5..9.
    frames2 = frames[:5] + [synth.frame_with_faces(W, H, AZ[:2], EL[:2], seed=i)
                            for i in range(5, 10)]
    video2 = d / "leaves.avi"
    synth.write_video(video2, frames2, fps=10.0)
    a = l2cs.L2CSArch.tiny()
    sd = random_l2cs_state_dict(np.random.default_rng(0), a.blocks, a.widths, a.stem_width,
                                a.expansion, a.num_bins)
    weights = d / "tiny_l2cs.pkl"
    write_torch_zip(weights, sd)
    return {"dir": d, "video": str(video), "video2": str(video2), "weights": str(weights)}


def _cfg(assets, out, **kw):
    base = dict(video=assets["video"], out=str(out), chunk_frames=4, progress=False,
                weights=assets["weights"], l2cs_arch="tiny", batch_size=4,
                discover_frames=3, facilitator_type="teacher")
    base.update(kw)
    return pipeline.PipelineConfig(**base)


def _check_table(path, n_frames, n_people, fps=10.0):
    with open(path) as f:
        assert f.readline().strip().split(",") == list(gt.COLUMNS + gt.FACE_COLUMNS)
    t = gt.read_table(str(path))  # the gaze task's reader; validates the table
    assert (t.num_frames, t.num_people) == (n_frames, n_people)
    assert t.fps == pytest.approx(fps)
    assert t.facilitator_type in gt.FACILITATOR_TYPES
    assert np.all((t.confidence >= 0) & (t.confidence <= 1))
    assert not (t.valid & ~np.isfinite(t.yaw)).any()
    return t


def _assert_same_table(path_a, path_b, gaze_atol):
    """Two tables with the same rows: yaw / pitch within gaze_atol rad, all else equal."""
    a, b = gt.read_table(str(path_a)), gt.read_table(str(path_b))
    assert (a.num_frames, a.num_people) == (b.num_frames, b.num_people)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    np.testing.assert_allclose(a.yaw, b.yaw, rtol=0, atol=gaze_atol)
    np.testing.assert_allclose(a.pitch, b.pitch, rtol=0, atol=gaze_atol)
    np.testing.assert_array_equal(a.face_box, b.face_box)
    np.testing.assert_array_equal(a.face_score, b.face_score)


def test_cli_with_tiny_weights_then_resume(assets, tmp_path):
    out = tmp_path / "gaze.csv"
    cmd = [sys.executable, "-m", "data_prep.video.cli", f"--video={assets['video']}",
           f"--weights={assets['weights']}", f"--out={out}", "--chunk_frames=4",
           "--max_frames=4", "--l2cs_arch=tiny", "--batch_size=4", "--noprogress",
           "--discover_frames=3", "--facilitator_type=teacher", "--cpu_devices=2"]
    # --cpu_devices must decide the device count: drop a forced count, keep other XLA flags
    # (e.g. --xla_cpu_max_isa=AVX2).
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    xla_flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
                 if not f.startswith("--xla_force_host_platform_device_count")]
    if xla_flags:
        env["XLA_FLAGS"] = " ".join(xla_flags)
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**env, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "coverage person 2" in r.stderr
    # --cpu_devices took effect before JAX started: the faces went over two devices.
    assert "faces split over 2 cpu device(s), batch 4" in r.stderr
    t = _check_table(out, 4, 3)
    assert t.valid.all() and np.isfinite(t.yaw).all() and np.isfinite(t.pitch).all()
    np.testing.assert_allclose(np.rad2deg(t.seat_azimuths_rad), AZ, atol=3.0)
    assert t.facilitator_person == 0 and t.facilitator_type == "teacher"
    assert t.extra["gaze_available"] is True and t.source.endswith(":l2cs-gaze360")
    assert t.extra["coverage"] == {"0": 1.0, "1": 1.0, "2": 1.0}
    part0 = parts.part_path(str(out), 0)
    assert part0.exists() and not parts.part_path(str(out), 1).exists()
    before = (part0.stat().st_mtime_ns, part0.read_bytes())

    # "Restart" without --max_frames: chunk 0 is skipped, 1 and 2 are computed.
    s = pipeline.run(_cfg(assets, out))
    assert s["chunks_skipped"] == [0] and s["chunks_written"] == [1, 2]
    assert s["frames_processed"] == N_FRAMES - 4
    assert (part0.stat().st_mtime_ns, part0.read_bytes()) == before
    t = _check_table(out, N_FRAMES, 3)
    # The gaze task turns it into episodes (short ones: the video has 10 frames).
    eps, counts = make_episodes(t, stride=2, length=4)
    assert counts["candidates"] == 4 and len(eps) == 4 and eps.fac.shape == (4, 4, 2)
    assert set(eps.facilitator_type) == {"teacher"}

    # The same table as an uninterrupted run. Chunk 0 came from the CLI on two devices and the
    # rest from this process: across device counts (and instruction sets) the L2CS angles
    # agree to float tolerance, not to the bit; everything else is identical.
    out2 = tmp_path / "straight.csv"
    s2 = pipeline.run(_cfg(assets, out2))
    assert s2["chunks_written"] == [0, 1, 2] and s2["chunks_skipped"] == []
    _assert_same_table(out, out2, gaze_atol=1e-5)
    m1, m2 = gt.read_meta(str(out)), gt.read_meta(str(out2))
    assert m1["seat_azimuths_rad"] == m2["seat_azimuths_rad"]

    # Resume on the same settings in the same process is bit-exact: drop one part and rerun.
    straight = out2.read_bytes()
    parts.part_path(str(out2), 1).unlink()
    s3 = pipeline.run(_cfg(assets, out2))
    assert s3["chunks_written"] == [1] and s3["chunks_skipped"] == [0, 2]
    assert out2.read_bytes() == straight

    # Changed settings with existing parts -> clear refusal, no output touched.
    with pytest.raises(ValueError, match=r"different settings.*stride"):
        pipeline.run(_cfg(assets, out, stride=2))


def test_looking_into_camera_is_zero_and_maps_back(assets, tmp_path):
    """A model that always says 'looking into the camera' (astronaut faces) gives table rows
    yaw = pitch = 0 (face-relative), and gaze_table.to_world of them is the reversed face
    direction: the gaze points back at the camera."""
    calls = []

    def looks_at_camera(faces_bgr):
        calls.append(len(faces_bgr))
        assert all(f.shape == (224, 224, 3) for f in faces_bgr)
        return np.zeros(len(faces_bgr)), np.zeros(len(faces_bgr))

    out = tmp_path / "g.csv"
    s = pipeline.run(pipeline.PipelineConfig(video=assets["video"], out=str(out), chunk_frames=4,
                                             progress=False, stride=3, discover_frames=3,
                                             facilitator_type="musician"),
                     gaze_estimator=looks_at_camera)
    # stride 3 -> frames 0, 3, 6, 9; chunks of 4 -> faces batched per chunk: 2, 1, 1 frames.
    assert calls == [6, 3, 3]
    t = _check_table(out, 4, 3, fps=10.0 / 3)  # table frame k = video frame 3k
    assert t.extra["stride"] == 3 and t.extra["video_fps"] == pytest.approx(10.0)
    assert t.valid.all()
    np.testing.assert_allclose(t.yaw, 0.0, atol=1e-6)
    np.testing.assert_allclose(t.pitch, 0.0, atol=1e-6)
    np.testing.assert_allclose(np.rad2deg(t.extra["seat_elevations_rad"]), EL, atol=3.0)
    az, el = gt.to_world(t.yaw, t.pitch, t.seat_azimuths_rad, t.extra["seat_elevations_rad"])
    for p in range(3):
        expected_az = eq.wrap_angle(np.deg2rad(AZ[p]) + np.pi)
        err = np.rad2deg(np.abs(eq.wrap_angle(az[:, p] - expected_az)))
        assert err.max() < 3.0, (p, err)
        np.testing.assert_allclose(np.rad2deg(el[:, p]), -EL[p], atol=3.0)
    assert s["coverage"] == {0: 1.0, 1: 1.0, 2: 1.0}


def test_without_weights_nan_gaze_and_coverage(assets, tmp_path, caplog):
    seats_json = tmp_path / "seats.json"
    seats_json.write_text(json.dumps({"seats": [{"azimuth_deg": a, "elevation_deg": e}
                                                for a, e in zip(AZ, EL, strict=False)],
                                      "facilitator": 1, "facilitator_type": "music_teacher"}))
    out = tmp_path / "nogaze.csv"
    with caplog.at_level(logging.INFO):
        s = pipeline.run(pipeline.PipelineConfig(video=assets["video2"], out=str(out),
                                                 seats=str(seats_json), chunk_frames=3,
                                                 progress=False))
    assert "L2CSNet_gaze360.pkl" in caplog.text and "must supply" in caplog.text
    t = _check_table(out, N_FRAMES, 3)
    # No gaze: valid = 0 everywhere (NaN angles); confidence > 0 iff a face was detected.
    assert np.isnan(t.yaw).all() and np.isnan(t.pitch).all() and not t.valid.any()
    found = t.confidence > 0
    assert found[:, :2].all() and found[:5, 2].all() and not found[5:, 2].any()
    assert s["coverage"] == {0: 1.0, 1: 1.0, 2: 0.5}
    assert t.facilitator_person == 1 and t.facilitator_type == "music_teacher"
    assert t.extra["gaze_available"] is False and t.extra["coverage"]["2"] == 0.5
    np.testing.assert_allclose(t.seat_azimuths_rad, np.deg2rad(AZ))
    rows = open(out).read().splitlines()[1:]
    assert {r.split(",")[3] for r in rows if r.split(",")[2] == "1"} == {"facilitator"}
    assert s["chunks_written"] == [0, 1, 2, 3]
    assert "coverage person 2 (participant, az 120.0°): 50.0% of 10 frames" in caplog.text
    eps, counts = make_episodes(t, stride=2, length=4)  # the gaze task copes: no episodes
    assert len(eps) == 0 and counts["candidates"] == 4


def test_facilitator_type_must_be_a_gaze_table_type(assets, tmp_path):
    with pytest.raises(ValueError, match=r"facilitator type 'unknown'.*teacher"):
        pipeline.run(pipeline.PipelineConfig(video=assets["video"], out=str(tmp_path / "o.csv"),
                                             progress=False, discover_frames=3))
    assert not (tmp_path / "o.csv").exists() and not parts.parts_dir(tmp_path / "o.csv").exists()


def test_bad_inputs(assets, tmp_path):
    with pytest.raises(decode.VideoError, match="nope.mp4"):
        pipeline.run(pipeline.PipelineConfig(video=str(tmp_path / "nope.mp4"),
                                             out=str(tmp_path / "o.csv"), progress=False))
    with pytest.raises(ValueError, match="--chunk_frames"):
        pipeline.run(pipeline.PipelineConfig(video=assets["video"], out=str(tmp_path / "o.csv"),
                                             chunk_frames=0))
    bad = tmp_path / "narrow.avi"
    synth.write_video(bad, [np.zeros((100, 100, 3), np.uint8)] * 2)
    with pytest.raises(ValueError, match=r"narrow.avi.*100x100 is not equirectangular"):
        pipeline.run(pipeline.PipelineConfig(video=str(bad), out=str(tmp_path / "o.csv"),
                                             progress=False))
    assert not (tmp_path / "o.csv").exists()


# ---------------------------------------------------------------- user errors, short videos
def _never_called(crop):
    raise AssertionError("the face detector ran before the settings were checked")


@pytest.mark.parametrize("case, match", [
    ("no_video", r"--video '.*nope\.mp4' not found"),
    ("video_is_dir", r"--video '.*' is not a file"),
    ("garbage_video", r"--video '.*garbage\.avi': OpenCV cannot open it"),
    ("no_seats_file", r"--seats '.*missing\.json' not found"),
    ("bad_seats_json", r"seats file '.*bad\.json': invalid JSON"),
    ("bad_seats_field", r"bad\.json: seats\[0\]\.azimuth_deg.*'east'"),
    ("no_weights_file", r"--weights '.*missing\.pkl' not found"),
    ("weights_not_zip", r"not_zip\.pkl: not a PyTorch zip checkpoint"),
    ("yunet_without_model", r"--detector=yunet needs --yunet_model"),
    ("bad_type", r"--facilitator_type must be lower-case letters.*'Robot 1'"),
    ("no_type", r"facilitator type 'unknown' \(--facilitator_type\) must be given"),
    ("seats_without_type", r"facilitator type 'unknown' \(the seats file '.*s\.json' or"),
    ("one_seat", r"the seats file '.*one\.json' gives 1 seat\(s\); a gaze table needs at least 2"),
    ("bad_chunk", r"--chunk_frames must be >= 1, got 0"),
    ("empty_video", r"--video '.*empty\.avi' is empty \(0 bytes\)"),
    ("duplicate_seats", r"dup\.json: seat 0 \(person0\) at azimuth -15\.000° and seat 1 "
                        r"\(person1\) at azimuth -15\.000° are 0\.000° apart, closer than two "
                        r"faces can be"),
])
def test_user_errors_come_first_and_name_the_input(assets, tmp_path, case, match):
    """Each user mistake is a UserError naming the file or flag, raised before seat discovery
    or any frame is processed (the detector never runs) and before anything is written."""
    from ibc_jax.errors import UserError

    (tmp_path / "garbage.avi").write_bytes(b"not a video" * 100)
    (tmp_path / "bad.json").write_text("{nope" if case == "bad_seats_json"
                                       else json.dumps({"seats": [{"azimuth_deg": "east"}]}))
    (tmp_path / "s.json").write_text(json.dumps({"azimuths_deg": AZ}))
    (tmp_path / "one.json").write_text(json.dumps({"azimuths_deg": [0]}))
    (tmp_path / "empty.avi").write_bytes(b"")
    (tmp_path / "dup.json").write_text(json.dumps({"azimuths_deg": [-15, -15, 75, 179],
                                                   "facilitator_type": "teacher"}))
    (tmp_path / "not_zip.pkl").write_bytes(b"\x80\x02}q\x00.")
    kw = {"no_video": dict(video=str(tmp_path / "nope.mp4")),
          "video_is_dir": dict(video=str(tmp_path)),
          "garbage_video": dict(video=str(tmp_path / "garbage.avi")),
          "no_seats_file": dict(seats=str(tmp_path / "missing.json")),
          "bad_seats_json": dict(seats=str(tmp_path / "bad.json")),
          "bad_seats_field": dict(seats=str(tmp_path / "bad.json")),
          "no_weights_file": dict(weights=str(tmp_path / "missing.pkl")),
          "weights_not_zip": dict(weights=str(tmp_path / "not_zip.pkl")),
          "yunet_without_model": dict(detector="yunet"),
          "bad_type": dict(facilitator_type="Robot 1"),
          "no_type": dict(facilitator_type="unknown"),
          "seats_without_type": dict(facilitator_type="unknown", seats=str(tmp_path / "s.json")),
          "one_seat": dict(seats=str(tmp_path / "one.json")),
          "bad_chunk": dict(chunk_frames=0),
          "empty_video": dict(video=str(tmp_path / "empty.avi")),
          "duplicate_seats": dict(seats=str(tmp_path / "dup.json"))}[case]
    out = tmp_path / "o.csv"
    with pytest.raises(UserError, match=match):
        pipeline.run(_cfg(assets, out, **kw), detector=_never_called)
    assert not out.exists() and not parts.parts_dir(out).exists()


@pytest.mark.parametrize("case", ["no_video", "no_type", "bad_devices"])
def test_cli_user_error_is_one_line(assets, tmp_path, case):
    video = str(tmp_path / "nope.mp4") if case == "no_video" else assets["video"]
    cmd = [sys.executable, "-m", "data_prep.video.cli", f"--video={video}",
           f"--out={tmp_path / 'o.csv'}", "--noprogress"]
    if case == "bad_devices":
        cmd.append("--cpu_devices=-1")
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ")
    assert {"no_video": "nope.mp4' not found", "no_type": "--facilitator_type",
            "bad_devices": "--cpu_devices must be >= 0"}[case] in last


def test_video_decoding_fewer_frames_than_declared_warns(tmp_path, caplog):
    """A truncated file (its header declares 60 frames, fewer decode): the run warns with both
    counts and records them in the sidecar and the summary; the table has the decoded ones."""
    import cv2

    frames = [synth.background(128, 64, seed=i) for i in range(60)]
    full = tmp_path / "full.avi"
    synth.write_video(full, frames, fps=10.0)
    short = tmp_path / "short.avi"
    short.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    cap = cv2.VideoCapture(str(short))
    declared, decoded = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0
    while cap.read()[0]:
        decoded += 1
    cap.release()
    assert declared == 60 and 10 < decoded < 50  # what the fixture relies on
    seats_json = tmp_path / "seats.json"
    seats_json.write_text(json.dumps({"azimuths_deg": [0, 180], "facilitator_type": "teacher"}))
    for video, n in ((short, decoded), (full, 60)):
        out = tmp_path / f"{video.stem}.csv"
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            s = pipeline.run(pipeline.PipelineConfig(video=str(video), out=str(out), stride=5,
                                                     seats=str(seats_json), chunk_frames=20,
                                                     progress=False))
        warned = f"declares 60 frames but only {decoded} could be decoded" in caplog.text
        assert warned == (video == short)
        t = gt.read_table(str(out))
        assert t.num_frames == len(range(0, n, 5))
        assert (t.extra["frames_declared"], t.extra["frames_decoded"]) == (60, n)
        assert (s["frames_declared"], s["frames_decoded"]) == (60, n)


# ---------------------------------------------------- discovery output, audit columns, sheets
def test_discovered_seats_are_written_and_can_be_passed_back(assets, tmp_path):
    out = tmp_path / "d.csv"
    s = pipeline.run(_cfg(assets, out, weights=None, facilitator_seat=1),
                     gaze_estimator=lambda f: (np.zeros(len(f)), np.zeros(len(f))))
    path = pipeline.seats_out_path(str(out))
    d = json.loads(open(path).read())
    np.testing.assert_allclose([x["azimuth_deg"] for x in d["seats"]], AZ, atol=3.0)
    assert d["facilitator"] == 1 and all(x["coverage"] == 1.0 for x in d["seats"])
    assert all(20 < x["face_width_deg"] < 40 for x in d["seats"])
    # The table's face columns: the face direction of each seat on every frame, and its score.
    t = gt.read_table(str(out))
    np.testing.assert_allclose(np.degrees(np.nanmedian(t.face_box[..., 0], 0)), AZ, atol=3.0)
    np.testing.assert_allclose(np.degrees(np.nanmedian(t.face_box[..., 1], 0)), EL, atol=3.0)
    assert (t.face_score > 0.5).all() and t.extra["face_tracks"] == {"0": 1, "1": 1, "2": 1}
    assert s["episodes"]["lenient"]["candidates"] == 0  # 10 frames: shorter than an episode
    # Passing the written file back gives the same table.
    out2 = tmp_path / "again.csv"
    pipeline.run(_cfg(assets, out2, weights=None, seats=path),
                 gaze_estimator=lambda f: (np.zeros(len(f)), np.zeros(len(f))))
    t2 = gt.read_table(str(out2))
    np.testing.assert_allclose(t2.face_box[..., :2], t.face_box[..., :2], atol=0.025)
    np.testing.assert_allclose(t2.face_box[..., 2], t.face_box[..., 2], rtol=0.1)  # Haar scales
    assert t2.facilitator_person == 1


def test_contact_sheets(assets, tmp_path):
    import cv2

    out = tmp_path / "c.csv"
    s = pipeline.run(_cfg(assets, out, weights=None, seats=None, contact_sheets=True,
                          video=assets["video2"]),
                     gaze_estimator=lambda f: (np.zeros(len(f)), np.zeros(len(f))))
    assert len(s["contact_sheets"]) == 3
    from data_prep.video import contact

    for k, path in enumerate(s["contact_sheets"]):
        img = cv2.imread(path)
        assert img.shape == (contact.TILE_PX, contact.TILE_PX * N_FRAMES, 3)
        tiles = img.reshape(contact.TILE_PX, N_FRAMES, contact.TILE_PX, 3).transpose(1, 0, 2, 3)
        green = [((t[..., 1] == 255) & (t[..., 0] == 0) & (t[..., 2] == 0)).sum() for t in tiles]
        # A green box on every tile with a face; seat 2's face leaves at frame 5: no box there.
        expected = [True] * N_FRAMES if k < 2 else [True] * 5 + [False] * 5
        assert [g > 20 for g in green] == expected, (k, green)


def test_too_few_discovered_seats_stop_with_one_line(assets, tmp_path):
    """A video with one face: discovery stops at once (no frame processed) with one line naming
    the seats file it wrote, which the user can complete and pass back."""
    one = tmp_path / "one.avi"
    synth.write_video(one, [synth.frame_with_faces(W, H, [30.0], seed=i) for i in range(4)])
    out = tmp_path / "o.csv"
    cmd = [sys.executable, "-m", "data_prep.video.cli", f"--video={one}", f"--out={out}",
           "--noprogress", "--discover_frames=2", "--facilitator_type=teacher"]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    import re

    m = re.match(r"error: seat discovery found 1 seat\(s\) \(azimuth (-?[\d.]+)°\)", last)
    assert m and abs(float(m.group(1)) - 30.0) < 3.0, last
    seats_file = pipeline.seats_out_path(str(out))
    assert f"--seats={seats_file}" in last and os.path.exists(seats_file)
    assert not out.exists() and not parts.parts_dir(out).exists()
    # No face at all: one line too.
    empty = tmp_path / "empty.avi"
    synth.write_video(empty, [synth.background(W, H, seed=i) for i in range(3)])
    cmd[3] = f"--video={empty}"
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: seat discovery: no face seen")


def test_a_second_job_on_one_output_is_refused_and_a_killed_runs_temp_files_removed(
        assets, tmp_path, caplog):
    from ibc_jax.errors import UserError

    out = tmp_path / "o.csv"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ibc_jax.io import lock\n"
         "with lock(sys.argv[1], 'x'):\n    print('locked', flush=True)\n    time.sleep(120)",
         f"{out}.lock"], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(UserError) as info:
            pipeline.run(_cfg(assets, out), detector=_never_called)
        assert str(info.value).startswith(f"{out}.lock: the video pipeline's output {out} is in "
                                          f"use by another job (PID {holder.pid})")
        assert os.listdir(tmp_path) == ["o.csv.lock"]
    finally:
        holder.kill()
        holder.wait()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    litter = [tmp_path / f"o.csv.tmp-{dead.pid}", tmp_path / f"o.meta.json.tmp-{dead.pid}"]
    for path in litter:
        path.write_text("half")
    with caplog.at_level(logging.WARNING):
        pipeline.run(_cfg(assets, out, max_frames=4))
    assert not any(p.exists() for p in litter)
    assert all(any(str(p) in r.getMessage() for r in caplog.records) for p in litter)
    _check_table(out, 4, 3)
