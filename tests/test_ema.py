"""The parameters' moving average (`optimizer.ema_decay`): the recurrence against numpy, acting
uses it, and it is checkpointed and resumed bit-exactly."""

import dataclasses

import jax
import numpy as np
import pytest

from ibc_jax.agents import IBCAgent, IBCConfig, MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.agents.common import OptimizerConfig
from ibc_jax.checkpoints import restore_latest
from ibc_jax.errors import UserError
from ibc_jax.normalizers import fit_normalization
from ibc_jax.training import TrainConfig, train

RNG = np.random.default_rng(0)
X = RNG.uniform(-1, 1, (128, 3)).astype(np.float32)
DATA = {"observation": X, "action": np.tanh(X[:, :2]).astype(np.float32)}
NORM = fit_normalization(DATA["observation"], DATA["action"], -1.0, 1.0, action_norm="minmax")
EMA = OptimizerConfig(ema_decay=0.9)


def test_the_average_follows_the_warmed_up_recurrence():
    agent = MSEAgent(MSEConfig(network=NetworkConfig(width=8, depth=2), optimizer=EMA), 3, 2)
    state = agent.init(jax.random.key(0), NORM)
    expected = jax.tree_util.tree_map(np.asarray, state.params)
    step = jax.jit(agent.train_step)
    batch = {k: v[:32] for k, v in DATA.items()}
    for t in range(15):
        state, _ = step(state, batch, jax.random.key(t))
        d = min(0.9, (1 + t) / (10 + t))  # 0.1, 0.18, …, then 0.9 from t = 80 on
        expected = jax.tree_util.tree_map(lambda e, p, d=d: d * e + (1 - d) * np.asarray(p),
                                          expected, state.params)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7),
                           state.ema_params, expected)
    # The average lags the raw parameters, so acting with it differs from acting with them.
    raw = state.replace(ema_params={})
    assert not np.allclose(agent.act(state, X[:8]), agent.act(raw, X[:8]), atol=1e-6)
    np.testing.assert_allclose(agent.act(state, X[:8]),
                               agent.act(raw.replace(params=state.ema_params), X[:8]), rtol=1e-6)


def test_without_ema_the_state_keeps_no_average():
    agent = MSEAgent(MSEConfig(network=NetworkConfig(width=8, depth=2)), 3, 2)
    assert agent.init(jax.random.key(0), NORM).ema_params == {}


def test_the_average_is_checkpointed_and_resumed_bit_exactly(tmp_path):
    config = IBCConfig(network=NetworkConfig(width=16, depth=2), num_counter_examples=4,
                       optimizer=EMA)
    agent = IBCAgent(config, 3, 2)
    fresh = lambda: agent.init(jax.random.key(0), NORM)
    cfg = TrainConfig(num_steps=30, batch_size=32, log_every=10, checkpoint_every=10)
    full, _ = train(agent, fresh(), DATA, cfg, workdir=str(tmp_path / "a"), progress=False)
    killed = str(tmp_path / "b")
    train(agent, fresh(), DATA, dataclasses.replace(cfg, num_steps=10), workdir=killed,
          progress=False)
    resumed, _ = train(agent, fresh(), DATA, cfg, workdir=killed, progress=False)
    jax.tree_util.tree_map(np.testing.assert_array_equal, full.ema_params, resumed.ema_params)
    restored = restore_latest(killed, fresh())
    jax.tree_util.tree_map(np.testing.assert_array_equal, restored.ema_params, full.ema_params)
    changed = jax.tree_util.tree_map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))),
                                     full.ema_params, fresh().ema_params)
    assert all(jax.tree_util.tree_leaves(changed))


@pytest.mark.parametrize("decay", [-0.1, 1.0])
def test_a_bad_decay_is_named(decay):
    with pytest.raises(UserError, match="ema_decay"):
        OptimizerConfig(ema_decay=decay)


def test_a_checkpoint_without_the_moving_average_is_not_restored_into_one(tmp_path):
    """A checkpoint of a state without `ema_params` cannot start a run that keeps a moving
    average: it is named (`CheckpointError`), not half-restored."""
    from ibc_jax import checkpoints

    agent = MSEAgent(MSEConfig(network=NetworkConfig(width=8, depth=2)), 3, 2)
    state = agent.init(jax.random.key(0), NORM)
    with checkpoints.checkpoint_manager(str(tmp_path)) as mngr:
        import orbax.checkpoint as ocp

        mngr.save(1, args=ocp.args.StandardSave(state))
        mngr.wait_until_finished()
    ema_agent = MSEAgent(MSEConfig(network=NetworkConfig(width=8, depth=2), optimizer=EMA), 3, 2)
    with pytest.raises(checkpoints.CheckpointError):
        restore_latest(str(tmp_path), ema_agent.init(jax.random.key(5), NORM))
