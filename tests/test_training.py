"""The training loop: resume-after-kill equality, logs, multi-device equality, bad schedules,
corrupt checkpoints, divergence."""

import dataclasses
import glob
import json
import logging
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from ibc_jax.agents import MSEAgent, MSEConfig, NetworkConfig, OptimizerConfig
from ibc_jax.checkpoints import CheckpointError, checkpoint_manager, restore_latest
from ibc_jax.errors import UserError
from ibc_jax.normalizers import fit_normalization
from ibc_jax.training import TrainConfig, TrainingDiverged, train

RNG = np.random.default_rng(0)
X = RNG.uniform(-1, 1, (512, 3)).astype(np.float32)
DATA = {"observation": X, "action": (X[:, :2] * 2.0).astype(np.float32)}
AGENT = MSEAgent(MSEConfig(network=NetworkConfig(width=16, depth=2, dropout_rate=0.1)), 3, 2)
NORM = fit_normalization(DATA["observation"], DATA["action"], -3.0, 3.0, action_norm="standard")
CFG = TrainConfig(num_steps=60, batch_size=32, log_every=10, checkpoint_every=20)


def fresh_state():
    return AGENT.init(jax.random.key(0), NORM)


def test_resume_after_kill_gives_the_same_run(tmp_path):
    full, full_hist = train(AGENT, fresh_state(), DATA, CFG, workdir=str(tmp_path / "a"),
                            progress=False)
    killed_dir = str(tmp_path / "b")
    # Killed after step 30 (its last checkpoint): the same run with a 30-step schedule.
    _, partial = train(AGENT, fresh_state(), DATA, dataclasses.replace(CFG, num_steps=30),
                       workdir=killed_dir, progress=False)
    assert partial[-1]["step"] == 30
    resumed, resumed_hist = train(AGENT, fresh_state(), DATA, CFG, workdir=killed_dir,
                                  progress=False)
    assert resumed_hist[0]["step"] == 40 and int(resumed.step) == 60
    jax.tree_util.tree_map(np.testing.assert_array_equal, full.params, resumed.params)
    assert resumed_hist == full_hist[3:]
    # metrics.jsonl holds each step once, in order, as the uninterrupted run's.
    with open(os.path.join(killed_dir, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f]
    assert [r["step"] for r in rows] == list(range(10, 61, 10))
    assert rows == full_hist
    restored = restore_latest(killed_dir, fresh_state())
    assert int(restored.step) == 60
    assert os.listdir(os.path.join(killed_dir, "tensorboard"))


def test_eval_fn_runs_on_schedule_and_at_end():
    calls = []
    cfg = TrainConfig(num_steps=50, batch_size=16, log_every=10, checkpoint_every=0, eval_every=20)
    _, hist = train(AGENT, fresh_state(), DATA, cfg, progress=False,
                    eval_fn=lambda s: calls.append(int(s.step)) or {"score": 1.0})
    assert calls == [20, 40, 50]
    assert [r["step"] for r in hist if "eval/score" in r] == [20, 40, 50]


def test_caller_state_survives_buffer_donation():
    state = fresh_state()
    train(AGENT, state, DATA, TrainConfig(num_steps=10, batch_size=16, log_every=10,
                                          checkpoint_every=0), progress=False)
    assert int(state.step) == 0 and np.isfinite(np.asarray(state.params["Dense_0"]["kernel"])).all()


@pytest.mark.parametrize("kwargs, field", [({"checkpoint_every": 15}, "checkpoint_every"),
                                           ({"num_steps": 0}, "num_steps"),
                                           ({"eval_every": 5}, "eval_every")])
def test_bad_schedule_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TrainConfig(log_every=10, **kwargs)


def test_bad_data_is_rejected():
    with pytest.raises(UserError, match="share a non-zero length"):
        train(AGENT, fresh_state(), {"observation": X, "action": X[:10, :2]}, CFG, progress=False)


def test_batch_larger_than_the_dataset_is_refused():
    cfg = TrainConfig(num_steps=10, batch_size=513, log_every=10, checkpoint_every=0)
    with pytest.raises(UserError, match=r"train.batch_size \(513\).*512 examples"):
        train(AGENT, fresh_state(), DATA, cfg, progress=False)


@pytest.fixture(scope="module")
def whole_run():
    """The uninterrupted 60-step run (params) and a run killed after step 40 (checkpoints at
    steps 20 and 40: `CFG.max_checkpoints` = 2 keeps both)."""
    import tempfile

    root = tempfile.mkdtemp()
    full, hist = train(AGENT, fresh_state(), DATA, CFG, workdir=os.path.join(root, "full"),
                       progress=False)
    killed = os.path.join(root, "killed")
    train(AGENT, fresh_state(), DATA, dataclasses.replace(CFG, num_steps=40), workdir=killed,
          progress=False)  # killed after step 40
    assert sorted(os.listdir(os.path.join(killed, "checkpoints"))) == ["20", "40"]
    return full, hist, killed


def _data_file(workdir, step):
    """The step's largest OCDBT data file (the arrays' b-tree and values)."""
    return max(glob.glob(os.path.join(workdir, "checkpoints", str(step), "*", "d", "*")),
               key=os.path.getsize)


def _flip(path):
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(path, "wb").write(bytes(data))


CORRUPTIONS = {
    "flipped_byte": lambda workdir, step: _flip(_data_file(workdir, step)),
    "truncated": lambda workdir, step: os.truncate(_data_file(workdir, step),
                                                   os.path.getsize(_data_file(workdir, step)) // 2),
    "empty_metadata": lambda workdir, step: open(
        os.path.join(workdir, "checkpoints", str(step), "default", "_METADATA"), "w").close(),
}


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return str(dst)


@pytest.mark.parametrize("corruption", sorted(CORRUPTIONS))
def test_a_corrupt_checkpoint_is_named_and_the_previous_one_resumes(whole_run, tmp_path, caplog,
                                                                     corruption):
    full, full_hist, killed = whole_run
    workdir = _copy(killed, tmp_path / "run")
    CORRUPTIONS[corruption](workdir, 40)
    bad = os.path.join(workdir, "checkpoints", "40")
    with caplog.at_level(logging.WARNING):
        assert int(restore_latest(workdir, fresh_state()).step) == 20
    assert any(bad in r.getMessage() for r in caplog.records), caplog.text
    resumed, hist = train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    # Resumed from step 20, the run is the uninterrupted one (batches depend on (seed, step)).
    assert [r["step"] for r in hist] == [30, 40, 50, 60] and hist == full_hist[2:]
    jax.tree_util.tree_map(np.testing.assert_array_equal, full.params, resumed.params)
    assert os.listdir(os.path.join(workdir, "bad_checkpoints")) == ["40"]


def test_a_checkpoint_with_nan_values_is_skipped(whole_run, tmp_path, caplog):
    _, full_hist, killed = whole_run
    workdir = _copy(killed, tmp_path / "run")
    nan_state = fresh_state().replace(step=jnp.int32(50), params=jax.tree_util.tree_map(
        lambda x: jnp.full_like(x, jnp.nan), fresh_state().params))
    with checkpoint_manager(workdir, max_to_keep=3) as mngr:
        mngr.save(50, args=ocp.args.StandardSave(nan_state))
        mngr.wait_until_finished()
    with caplog.at_level(logging.WARNING):
        assert int(restore_latest(workdir, fresh_state()).step) == 40
    assert any(os.path.join(workdir, "checkpoints", "50") in r.getMessage() and "NaN" in
               r.getMessage() for r in caplog.records), caplog.text
    _, hist = train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert hist == full_hist[4:]


def test_no_usable_checkpoint_is_a_user_error_naming_the_directory(whole_run, tmp_path):
    _, _, killed = whole_run
    workdir = _copy(killed, tmp_path / "run")
    for step in (20, 40):
        _flip(_data_file(workdir, step))
    ckpts = os.path.join(workdir, "checkpoints")
    for call in (lambda: restore_latest(workdir, fresh_state()),
                 lambda: train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)):
        with pytest.raises(CheckpointError, match=f"{ckpts}.*Delete {ckpts}") as info:
            call()
        assert isinstance(info.value, UserError)
        assert f"{ckpts}/40 " in str(info.value) and f"{ckpts}/20 " in str(info.value)
    assert sorted(os.listdir(ckpts)) == ["20", "40"]  # nothing moved or deleted


def test_divergence_stops_training_and_saves_nothing_non_finite(tmp_path):
    agent = MSEAgent(MSEConfig(network=NetworkConfig(width=16, depth=2),
                               optimizer=OptimizerConfig(learning_rate=1e30)), 3, 2)
    cfg = TrainConfig(num_steps=40, batch_size=32, log_every=10, checkpoint_every=10)
    workdir = str(tmp_path / "run")
    with pytest.raises(TrainingDiverged, match=r"steps 1-10.*optimizer.learning_rate"):
        train(agent, agent.init(jax.random.key(0), NORM), DATA, cfg, workdir=workdir,
              progress=False)
    assert not os.listdir(os.path.join(workdir, "checkpoints"))
    metrics = os.path.join(workdir, "metrics.jsonl")
    assert not os.path.exists(metrics) or open(metrics).read() == ""


MULTI_DEVICE_SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    from ibc_jax.agents import IBCAgent, IBCConfig, NetworkConfig
    from ibc_jax.samplers import LangevinConfig
    from ibc_jax.normalizers import fit_normalization
    from ibc_jax.training import TrainConfig, data_mesh, train
    assert jax.device_count() == 2, jax.devices()
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (256, 2)).astype(np.float32)
    data = {"observation": x, "action": x[:, :1] * x[:, 1:]}
    agent = IBCAgent(IBCConfig(network=NetworkConfig(width=16, depth=2),
                               langevin=LangevinConfig(num_iterations=5)), 2, 1)
    norm = fit_normalization(data["observation"], data["action"], -1, 1)
    cfg = TrainConfig(num_steps=20, batch_size=32, log_every=10, checkpoint_every=0)
    out = []
    for mesh in (None, data_mesh()):
        _, hist = train(agent, agent.init(jax.random.key(0), norm), data, cfg, mesh=mesh,
                        progress=False)
        out.append([h["train/loss"] for h in hist])
    print("LOSSES", out)
    np.testing.assert_allclose(out[0], out[1], rtol=1e-4)
    print("MULTI_DEVICE_OK")
""")


def test_two_devices_give_the_same_losses_as_one():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    result = subprocess.run([sys.executable, "-c", MULTI_DEVICE_SCRIPT], env=env,
                            capture_output=True, text=True, timeout=300)
    assert "MULTI_DEVICE_OK" in result.stdout, result.stdout + result.stderr


# -- a run killed mid-write, run twice, or out of disk space -----------------------------------

def test_a_torn_last_metrics_line_is_dropped_and_the_log_cut_to_the_checkpoint(whole_run, tmp_path,
                                                                           caplog):
    full, full_hist, killed = whole_run
    workdir = _copy(killed, tmp_path / "run")
    log = os.path.join(workdir, "metrics.jsonl")
    # Killed by a full disk while writing step 50's row, after the step-40 checkpoint.
    with open(log, "a") as f:
        f.write(json.dumps(full_hist[4])[:25])
    with caplog.at_level(logging.WARNING):
        _, hist = train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert any(log in r.getMessage() and "line 5" in r.getMessage() for r in caplog.records)
    assert hist == full_hist[4:]
    with open(log) as f:
        rows = [json.loads(line) for line in f]
    assert rows == full_hist  # each step once, no duplicated row


def test_a_corrupt_metrics_line_before_the_last_is_one_user_error(whole_run, tmp_path):
    _, _, killed = whole_run
    workdir = _copy(killed, tmp_path / "run")
    log = os.path.join(workdir, "metrics.jsonl")
    lines = open(log).read().splitlines()
    lines[1] = lines[1][:10]
    open(log, "w").write("\n".join(lines) + "\n")
    with pytest.raises(UserError) as info:
        train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert str(info.value).startswith(f"{log}: line 2: not a metrics row")
    assert "\n" not in str(info.value)


def test_a_second_job_on_the_run_directory_is_refused(tmp_path):
    from ibc_jax.io import LockedError

    workdir = str(tmp_path / "run")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ibc_jax.io import lock\n"
         "with lock(sys.argv[1], 'x'):\n    print('locked', flush=True)\n    time.sleep(120)",
         os.path.join(workdir, ".lock")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(LockedError) as info:
            train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
        assert str(info.value).startswith(f"{os.path.join(workdir, '.lock')}: the training run "
                                          f"in {workdir} is in use by another job "
                                          f"(PID {holder.pid})")
        assert sorted(os.listdir(workdir)) == [".lock"]  # nothing touched
    finally:
        holder.kill()
        holder.wait()
    _, hist = train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert hist[-1]["step"] == 60


def test_a_killed_jobs_litter_is_removed_on_the_next_run(whole_run, tmp_path, caplog):
    _, full_hist, killed = whole_run
    workdir = _copy(killed, tmp_path / "run")
    tmp_step = os.path.join(workdir, "checkpoints", "60.orbax-checkpoint-tmp-1700000000")
    os.makedirs(os.path.join(tmp_step, "default"))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tmp_file = os.path.join(workdir, f"metrics.jsonl.tmp-{dead.pid}")
    open(tmp_file, "w").write("{half")
    with caplog.at_level(logging.WARNING):
        _, hist = train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert hist == full_hist[4:]
    assert not os.path.exists(tmp_step) and not os.path.exists(tmp_file)
    text = " ".join(r.getMessage() for r in caplog.records)
    assert tmp_step in text and tmp_file in text
    assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["40", "60"]


def test_a_full_disk_while_logging_is_one_line_naming_the_log(tmp_path, monkeypatch):
    import errno

    from ibc_jax.io import FileSystemError

    workdir = str(tmp_path / "run")
    real_open = open

    def full_after_first_row(file, mode="r", *args, **kwargs):
        if str(file).endswith("metrics.jsonl") and "a" in mode and os.path.exists(file):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr("builtins.open", full_after_first_row)
    with pytest.raises(FileSystemError) as info:
        train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert str(info.value) == (f"{os.path.join(workdir, 'metrics.jsonl')}: cannot write (No "
                               "space left on device; the disk is full: free space or choose "
                               "another directory)")


def test_a_full_disk_while_saving_a_checkpoint_names_the_checkpoint_directory(tmp_path,
                                                                              monkeypatch):
    import errno

    from ibc_jax.io import FileSystemError

    def full(self, *args, **kwargs):
        try:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError as e:  # orbax / tensorstore wrap the OS error
            raise ValueError("tensorstore write failed") from e

    monkeypatch.setattr(ocp.CheckpointManager, "save", full)
    workdir = str(tmp_path / "run")
    with pytest.raises(FileSystemError) as info:
        train(AGENT, fresh_state(), DATA, CFG, workdir=workdir, progress=False)
    assert str(info.value) == (f"{os.path.join(workdir, 'checkpoints')}: cannot save a "
                               "checkpoint (No space left on device; the disk is full: free "
                               "space or choose another directory)")
