"""360° videos -> gaze tables on Apache Beam (`data_prep.video.beam`): the tables of the
single-process pipeline, byte for byte, chunks spread over workers, resumable after a kill.

Skipped when Apache Beam is not installed (`pip install -e ".[beam]"`, `make test-scale`)."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("apache_beam", reason="Apache Beam is an optional extra: "
                    "pip install -e '.[beam]' (make test-scale)")

from data_prep.video import beam, l2cs, parts, pipeline  # noqa: E402
from tests.data_prep import synth  # noqa: E402
from tests.data_prep.torch_fixtures import random_l2cs_state_dict, write_torch_zip  # noqa: E402

W, H = 512, 256
N_FRAMES = 10
SEATINGS = {"a": [-120.0, 0.0, 120.0], "b": [-90.0, 30.0, 150.0], "c": [-150.0, -30.0, 60.0]}
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SETTINGS = dict(chunk_frames=4, l2cs_arch="tiny", batch_size=4, discover_frames=3,
                facilitator_type="teacher")


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("videos")
    for v, (name, az) in enumerate(SEATINGS.items()):
        frames = [synth.frame_with_faces(W, H, az, [0.0, 10.0, -5.0], seed=10 * v + i)
                  for i in range(N_FRAMES)]
        synth.write_video(d / f"{name}.avi", frames, fps=10.0)
    a = l2cs.L2CSArch.tiny()
    write_torch_zip(d / "tiny_l2cs.pkl", random_l2cs_state_dict(
        np.random.default_rng(0), a.blocks, a.widths, a.stem_width, a.expansion, a.num_bins))
    return d


def _base(assets):
    return pipeline.PipelineConfig(video="-", out="-", weights=str(assets / "tiny_l2cs.pkl"),
                                   progress=False, **SETTINGS)


def _outputs(folder, name):
    return [folder / f"{name}{ext}" for ext in (".csv", ".meta.json", ".seats.json")]


def test_in_process_beam_writes_the_pipeline_tables(assets, tmp_path):
    """The DirectRunner in this process (one worker) against `pipeline.run` per video, same
    process, same devices: every table, sidecar and discovered seats file byte-identical; a
    second run leaves every table as it is; a deleted part is the only chunk recomputed."""
    base = _base(assets)
    configs = beam.video_configs([str(assets / "*.avi")], str(tmp_path / "beam"), base)
    assert sorted(configs) == sorted(SEATINGS)
    rows = beam.run(configs, base, beam.WorkerSettings(), [], str(tmp_path / "beam"))
    assert [(r["key"], r["status"], r["chunks_written"]) for r in rows] == [
        (k, "written", [0, 1, 2]) for k in sorted(SEATINGS)]
    for name, cfg in configs.items():
        import dataclasses

        pipeline.run(dataclasses.replace(cfg, out=str(tmp_path / "seq" / f"{name}.csv")))
        for a, b in zip(_outputs(tmp_path / "beam", name), _outputs(tmp_path / "seq", name),
                        strict=True):
            assert a.read_bytes() == b.read_bytes(), a
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "beam").rglob("*")
              if p.name != beam.SUMMARY}
    rows = beam.run(configs, base, beam.WorkerSettings(), [], str(tmp_path / "beam"))
    assert {r["status"] for r in rows} == {"done"}
    assert stamps == {p: p.stat().st_mtime_ns for p in stamps}
    # A table removed (its parts kept): merged again from the parts, nothing recomputed; a part
    # removed on top: only that chunk is.
    (tmp_path / "beam" / "b.csv").unlink()
    parts.part_path(str(tmp_path / "beam" / "b.csv"), 1).unlink()
    rows = {r["key"]: r for r in beam.run(configs, base, beam.WorkerSettings(), [],
                                          str(tmp_path / "beam"))}
    assert (rows["a"]["status"], rows["c"]["status"]) == ("done", "done")
    assert rows["b"]["status"] == "written"
    assert (rows["b"]["chunks_skipped"], rows["b"]["chunks_written"]) == ([0, 2], [1])
    assert (tmp_path / "beam" / "b.csv").read_bytes() == (tmp_path / "seq" / "b.csv").read_bytes()


def test_a_bad_video_fails_alone(assets, tmp_path):
    """A video that cannot be decoded is reported with its one-line error; the others' tables
    are written."""
    (tmp_path / "broken.avi").write_bytes(b"not a video" * 50)
    base = _base(assets)
    configs = beam.video_configs([str(assets / "a.avi"), str(tmp_path / "broken.avi")],
                                 str(tmp_path / "out"), base)
    rows = {r["key"]: r for r in beam.run(configs, base, beam.WorkerSettings(), [],
                                          str(tmp_path / "out"))}
    assert rows["a"]["status"] == "written"
    assert rows["broken"]["status"] == "failed"
    assert "broken.avi': OpenCV cannot open it" in rows["broken"]["error"]
    assert not (tmp_path / "out" / "broken.csv").exists()


def test_video_configs_refuse_clashes(assets, tmp_path):
    from ibc_jax.errors import UserError

    other = tmp_path / "a.avi"
    other.write_bytes((assets / "a.avi").read_bytes())
    with pytest.raises(UserError, match=r"would both write .*a\.csv"):
        beam.video_configs([str(assets / "a.avi"), str(other)], str(tmp_path), _base(assets))
    with pytest.raises(UserError, match=r"--videos: '.*nothing\*\.mp4' matches no file"):
        beam.video_configs([str(tmp_path / "nothing*.mp4")], str(tmp_path), _base(assets))


# ------------------------------------------------------- multi-process, against the CLI
def _env():
    """The subprocesses decide their own device count (`--cpu_devices=1`)."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    keep = [f for f in os.environ.get("XLA_FLAGS", "").split()
            if not f.startswith("--xla_force_host_platform_device_count")]
    if keep:
        env["XLA_FLAGS"] = " ".join(keep)
    return {**env, "JAX_PLATFORMS": "cpu"}


def _flags(assets):
    return [f"--weights={assets / 'tiny_l2cs.pkl'}", "--cpu_devices=1", "--noprogress",
            *(f"--{k}={v}" for k, v in SETTINGS.items())]


def _beam_cmd(assets, out_dir):
    return [sys.executable, "-m", "data_prep.video.beam_cli", f"--videos={assets / '*.avi'}",
            f"--out_dir={out_dir}", *_flags(assets), "--",
            "--direct_running_mode=multi_processing", "--direct_num_workers=2"]


def _parts(out_dir):
    return {p: (p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(out_dir.glob("*.csv.parts/part-*.csv"))}


@pytest.mark.slow
def test_two_workers_write_the_cli_tables_and_resume_after_a_kill(assets, tmp_path):
    """`data_prep.video.cli` on each video one after the other against `beam_cli` with the
    DirectRunner's two worker processes (`--cpu_devices=1` in both, so the L2CS runs on one
    device everywhere): byte-identical tables, sidecars and seats files. A Beam run killed
    (SIGKILL, workers included) once its first part is written and run again computes only
    the chunks without a part and ends with the same tables; a third run touches nothing."""
    seq, out = tmp_path / "seq", tmp_path / "beam"
    t0 = time.time()
    for name in SEATINGS:
        r = subprocess.run([sys.executable, "-m", "data_prep.video.cli",
                            f"--video={assets / (name + '.avi')}", f"--out={seq / name}.csv",
                            *_flags(assets)], cwd=REPO, env=_env(), capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
    t_seq = time.time() - t0
    t0 = time.time()
    r = subprocess.run(_beam_cmd(assets, out), cwd=REPO, env=_env(), capture_output=True,
                       text=True, timeout=600)
    t_beam = time.time() - t0
    assert r.returncode == 0, r.stderr[-3000:]
    assert "3 video(s)" in r.stdout and "3 table(s) written" in r.stdout
    print(f"\nsequential CLI, 3 videos: {t_seq:.1f} s; Beam, 2 workers: {t_beam:.1f} s")
    summary = json.loads((out / beam.SUMMARY).read_text())
    assert [(s["key"], s["chunks_written"]) for s in summary] == [
        (k, [0, 1, 2]) for k in sorted(SEATINGS)]
    for name in SEATINGS:
        for a, b in zip(_outputs(out, name), _outputs(seq, name), strict=True):
            assert a.read_bytes() == b.read_bytes(), a

    killed = tmp_path / "killed"
    proc = subprocess.Popen(_beam_cmd(assets, killed), cwd=REPO, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 300
    while not _parts(killed) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = _parts(killed)
    assert before and len(before) < 9, sorted(before)
    r = subprocess.run(_beam_cmd(assets, killed), cwd=REPO, env=_env(), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = {s["key"]: s for s in json.loads((killed / beam.SUMMARY).read_text())}
    for name in SEATINGS:
        had = sorted(int(p.stem.split("-")[1]) for p in before if p.parent.name == f"{name}.csv.parts")
        assert summary[name]["chunks_skipped"] == had
        assert summary[name]["chunks_written"] == sorted(set(range(3)) - set(had))
        for a, b in zip(_outputs(killed, name), _outputs(seq, name), strict=True):
            assert a.read_bytes() == b.read_bytes(), a
    assert {p: _parts(killed)[p] for p in before} == before  # untouched
    everything = {p: p.stat().st_mtime_ns for p in killed.rglob("*") if p.name != beam.SUMMARY}
    r = subprocess.run(_beam_cmd(assets, killed), cwd=REPO, env=_env(), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0 and "3 already done" in r.stdout, r.stdout + r.stderr[-2000:]
    assert everything == {p: p.stat().st_mtime_ns for p in everything}


def test_cli_user_errors_are_one_line(assets, tmp_path):
    cases = {"--videos": [f"--videos={tmp_path / 'none*.avi'}", f"--out_dir={tmp_path}"],
             "--out_dir": [f"--videos={assets / 'a.avi'}"],
             "--weights": [f"--videos={assets / 'a.avi'}", f"--out_dir={tmp_path}",
                           f"--weights={tmp_path / 'missing.pkl'}"]}
    for flag, args in cases.items():
        r = subprocess.run([sys.executable, "-m", "data_prep.video.beam_cli", *args], cwd=REPO,
                           env=_env(), capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr[-2000:]
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith("error: ") and flag in last and "Traceback" not in r.stderr, last
