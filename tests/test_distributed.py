"""Multi-process training (`ibc_jax.distributed`, `ibc_jax.training.train` over a mesh of
several processes): two local CPU processes (gloo, coordinator on 127.0.0.1) train the gaze IBC
agent with the losses of one process on the same global batch, resume from their checkpoint,
and only process 0 writes the logs."""
import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from ibc_jax import distributed
from ibc_jax.errors import UserError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RTOL = 1e-4  # losses of 2 processes x 1 device against 1 process (the batch's sum reordered)


@pytest.mark.parametrize("spec, match", [
    (dict(coordinator_address="127.0.0.1"), r"--coordinator_address must be host:port"),
    (dict(num_processes=0), r"--num_processes must be >= 1, got 0"),
    (dict(process_id=-1), r"--process_id must be >= 0"),
    (dict(num_processes=2, process_id=2), r"--process_id \(2\) must be below --num_processes"),
])
def test_bad_cluster_flags_are_named(spec, match):
    with pytest.raises(UserError, match=match):
        distributed.initialize(distributed.ClusterSpec(**spec))


def test_one_process_without_flags_is_left_alone():
    assert distributed.initialize(distributed.ClusterSpec()) is False
    assert distributed.process_count() == 1 and distributed.is_primary()
    assert not distributed.spans_processes(None)
    from ibc_jax.training import data_mesh

    mesh = data_mesh()
    assert not distributed.spans_processes(mesh)
    tree = {"x": np.arange(6.0).reshape(2, 3), "key": jax.random.key(3)}
    g = distributed.global_replicated(tree, mesh)
    np.testing.assert_array_equal(g["x"], tree["x"])
    assert g["x"].sharding.is_fully_replicated and len(g["x"].sharding.device_set) == mesh.size
    np.testing.assert_array_equal(jax.random.key_data(g["key"]), jax.random.key_data(tree["key"]))
    assert distributed.local_replica(g)["x"] is g["x"]  # process-local already
    calls = []
    assert distributed.primary_first(lambda: calls.append(1) or "built", "t") == "built"
    assert calls == [1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    return {**env, "JAX_PLATFORMS": "cpu", "JAX_CPU_COLLECTIVES_IMPLEMENTATION": "gloo"}


def _two_processes(tmp_path, workdir, steps: int) -> dict:
    """Ranks 0 and 1 of one run; -> what rank 0 wrote."""
    port, out = _port(), tmp_path / f"out-{steps}.json"
    procs = [subprocess.Popen(
        [sys.executable, "-m", "tests.distributed_worker", f"--out={out}",
         f"--workdir={workdir}", f"--steps={steps}", f"--coordinator=127.0.0.1:{port}",
         "--num_processes=2", f"--process_id={rank}"], cwd=REPO, env=_env(),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for rank in (0, 1)]
    logs = [p.communicate(timeout=600)[0] for p in procs]
    for p, log in zip(procs, logs, strict=True):
        assert p.returncode == 0, log[-3000:]
    return json.loads(out.read_text())


def _losses(history):
    return [(r["step"], r["train/loss"]) for r in history]


@pytest.mark.slow
def test_two_processes_train_like_one_and_resume(tmp_path):
    from tests.distributed_worker import tiny_run

    ref = tiny_run(str(tmp_path / "one"), 40, None)  # this process, one device, no mesh
    assert ref["processes"] == 1 and ref["step"] == 40
    workdir = tmp_path / "two"
    # Killed after step 20 (its checkpoint), as a 20-step schedule; then resumed to 40.
    first = _two_processes(tmp_path, workdir, 20)
    assert (first["processes"], first["devices"], first["step"]) == (2, 2, 20)
    resumed = _two_processes(tmp_path, workdir, 40)
    assert resumed["step"] == 40
    assert [s for s, _ in _losses(resumed["history"])] == [30, 40]  # resumed at 20
    got = _losses(first["history"]) + _losses(resumed["history"])
    want = _losses(ref["history"])
    assert [s for s, _ in got] == [s for s, _ in want] == [10, 20, 30, 40]
    np.testing.assert_allclose([v for _, v in got], [v for _, v in want], rtol=RTOL)
    rows = first["history"] + resumed["history"]
    np.testing.assert_allclose([r["train/grad_norm"] for r in rows],
                               [r["train/grad_norm"] for r in ref["history"]], rtol=RTOL)
    # Energies themselves may drift by a constant: InfoNCE's gradient on the last layer's bias
    # is zero up to rounding, and Adam scales that rounding noise up, differently for another
    # summation order (one process with two devices drifts the same way). Their gap is what
    # training shapes.
    gap = lambda rs: [r["train/energy_expert"] - r["train/energy_counter"] for r in rs]
    np.testing.assert_allclose(gap(rows), gap(ref["history"]), rtol=1e-3, atol=1e-6)
    # The returned state (each process' replica) acts like the one-process state.
    np.testing.assert_allclose(resumed["actions"], ref["actions"], atol=1e-3)
    # Process 0 alone wrote metrics.jsonl: each step once, in order.
    rows = [json.loads(line) for line in open(workdir / "metrics.jsonl")]
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    assert sorted(os.listdir(workdir / "checkpoints")) == ["20", "40"]


# `--config` first: ml_collections' overrides must follow it on the command line.
TINY_RUN = ["--config=experiments/configs/gaze.py:run", "--config.task.num_frames=450",
            "--config.task.eval_episodes=4", "--config.task.labels=teacher",
            "--config.task.designs=paper", "--config.ibc.langevin.num_iterations=2",
            "--config.ibc.inference.num_action_samples=16",
            *(f"--config.{a}.train.{k}={v}" for a in ("ibc", "mse")
              for k, v in (("num_steps", 20), ("log_every", 10), ("checkpoint_every", 10)))]


@pytest.mark.slow
def test_the_gaze_job_on_two_processes(tmp_path):
    """`experiments.gaze.run` on ranks 0 and 1: process 0 builds the corpus and shards, both
    train and evaluate, process 0 alone prints the progress and writes the tables."""
    port = _port()
    dirs = [f"--config.task.{k}_dir={tmp_path / k}" for k in ("corpus", "data", "runs", "results")]
    procs = [subprocess.Popen(
        [sys.executable, "-m", "experiments.gaze.run", f"--coordinator_address=127.0.0.1:{port}",
         "--num_processes=2", f"--process_id={rank}", *TINY_RUN, *dirs], cwd=REPO, env=_env(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for rank in (0, 1)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    assert "» report" in outs[0][0] and "built the default simulated corpus" in outs[0][0]
    assert "» corpus" not in outs[1][0] and "report" not in outs[1][0]  # rank 1: no progress
    assert (tmp_path / "results" / "tables.md").exists()
    for agent in ("ibc", "mse"):
        (cell,) = (tmp_path / "runs").glob(f"{agent}-*/teacher_fold0")
        rows = [json.loads(line) for line in open(cell / "metrics.jsonl")]
        assert [r["step"] for r in rows] == [10, 20]
        assert json.loads((cell / "operative_config.json").read_text())["devices"] == 2
        assert list(cell.glob("evals/*/eval.json"))
