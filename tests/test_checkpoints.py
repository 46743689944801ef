"""ibc_jax/checkpoints.py: which states count as finite, which directories hold a checkpoint,
the newest good checkpoint restored and the bad ones set aside."""

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from ibc_jax import checkpoints
from ibc_jax.agents import MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.normalizers import fit_normalization

X = np.random.default_rng(0).uniform(-1, 1, (64, 3)).astype(np.float32)
NORM = fit_normalization(X, X[:, :2], -3.0, 3.0, action_norm="standard")
AGENT = MSEAgent(MSEConfig(network=NetworkConfig(width=8, depth=2)), 3, 2)


def test_all_finite_looks_at_every_float_leaf_and_ignores_integers():
    tree = {"w": jnp.ones((2, 2)), "step": jnp.int32(3), "b": np.zeros(3, np.float32)}
    assert bool(checkpoints.all_finite(tree))
    for bad in (np.nan, np.inf, -np.inf):
        assert not bool(checkpoints.all_finite({**tree, "b": np.array([0.0, bad, 0.0])}))
    assert bool(checkpoints.all_finite({"step": jnp.int32(1)}))   # no float leaf at all
    assert bool(checkpoints.all_finite({}))


def test_has_checkpoint_needs_a_finished_step_directory(tmp_path):
    assert not checkpoints.has_checkpoint(str(tmp_path))
    (tmp_path / "checkpoints").mkdir()
    assert not checkpoints.has_checkpoint(str(tmp_path))
    (tmp_path / "checkpoints" / "5.orbax-checkpoint-tmp-1").mkdir()   # a save in flight
    assert not checkpoints.has_checkpoint(str(tmp_path))
    (tmp_path / "checkpoints" / "5").mkdir()
    assert checkpoints.has_checkpoint(str(tmp_path))


def _save_steps(workdir, states: dict):
    with checkpoints.checkpoint_manager(str(workdir), max_to_keep=5) as mngr:
        for step, state in states.items():
            mngr.save(step, args=ocp.args.StandardSave(state))
        mngr.wait_until_finished()


def test_the_newest_finite_checkpoint_is_restored_and_the_bad_ones_set_aside(tmp_path):
    good = AGENT.init(jax.random.key(0), NORM)
    nan = jax.tree_util.tree_map(lambda x: x * np.nan if jnp.issubdtype(x.dtype, jnp.inexact)
                                 else x, good)
    _save_steps(tmp_path, {1: good, 2: nan})
    target = AGENT.init(jax.random.key(1), NORM)
    with checkpoints.checkpoint_manager(str(tmp_path)) as mngr:
        state, bad = checkpoints.restore_good(mngr, target)
        assert bad == [2]
        checkpoints.set_aside(mngr, str(tmp_path), bad)
        assert mngr.all_steps() == [1]
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(good),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert (tmp_path / "bad_checkpoints" / "2").is_dir()
    assert not (tmp_path / "checkpoints" / "2").exists()
    # restore_latest: the same good state; no checkpoints directory: None.
    again = checkpoints.restore_latest(str(tmp_path), target)
    assert bool(checkpoints.all_finite(again))
    assert checkpoints.restore_latest(str(tmp_path / "none"), target) is None


def test_only_bad_checkpoints_is_one_error_naming_each(tmp_path):
    good = AGENT.init(jax.random.key(0), NORM)
    nan = jax.tree_util.tree_map(lambda x: x * np.nan if jnp.issubdtype(x.dtype, jnp.inexact)
                                 else x, good)
    _save_steps(tmp_path, {3: nan})
    with pytest.raises(checkpoints.CheckpointError,
                       match=r"no checkpoint under .*checkpoints is usable: .*3 holds NaN or inf"):
        checkpoints.restore_latest(str(tmp_path), good)
