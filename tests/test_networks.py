"""Networks: shapes, the original initialisation, normalisation variants, bad configs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ibc_jax.errors import UserError
from ibc_jax.networks import MSEMLP, EnergyMLP, MLPDropoutTrunk, NetworkConfig, ResNetDenseTrunk


def test_energy_mlp_shapes_and_concatenated_input():
    net = EnergyMLP(NetworkConfig(width=16, depth=4))
    variables = net.init(jax.random.key(0), jnp.zeros((1, 5)), jnp.zeros((1, 2)))
    assert variables["params"]["ResNetDenseTrunk_0"]["Dense_0"]["kernel"].shape == (7, 16)
    out = net.apply(variables, jnp.ones((8, 5)), jnp.ones((8, 2)))
    assert out.shape == (8,)
    # depth 4 = projection + 2 blocks × 2 layers, + the energy head.
    assert len(variables["params"]["ResNetDenseTrunk_0"]) == 5


def test_original_init_is_normal_005():
    net = ResNetDenseTrunk(NetworkConfig(width=512, depth=2))
    params = net.init(jax.random.key(0), jnp.zeros((1, 256)))["params"]
    kernel = np.asarray(params["Dense_1"]["kernel"])
    bias = np.asarray(params["Dense_1"]["bias"])
    assert kernel.std() == pytest.approx(0.05, rel=0.02)
    assert abs(kernel.mean()) < 1e-3 and bias.std() == pytest.approx(0.05, rel=0.2)


def test_residual_block_matches_manual_forward():
    net = ResNetDenseTrunk(NetworkConfig(width=4, depth=2))
    x = jax.random.normal(jax.random.key(1), (3, 6))
    params = net.init(jax.random.key(2), x)["params"]
    dense = lambda name, h: h @ params[name]["kernel"] + params[name]["bias"]
    h = dense("Dense_0", x)
    y = dense("Dense_2", jax.nn.relu(dense("Dense_1", jax.nn.relu(h))))
    np.testing.assert_allclose(net.apply({"params": params}, x), h + y, rtol=1e-5, atol=1e-6)


def test_mlp_dropout_trunk_matches_manual_forward():
    net = MLPDropoutTrunk(NetworkConfig(width=5, depth=3, layers="mlp"))
    x = jax.random.normal(jax.random.key(3), (4, 6))
    params = net.init(jax.random.key(4), x)["params"]
    h = x
    for i in range(3):
        h = jax.nn.relu(h @ params[f"Dense_{i}"]["kernel"] + params[f"Dense_{i}"]["bias"])
    np.testing.assert_allclose(net.apply({"params": params}, x), h, rtol=1e-5, atol=1e-6)


def test_energy_mlp_with_mlp_layers_uses_plain_trunk():
    net = EnergyMLP(NetworkConfig(width=8, depth=3, layers="mlp"))
    variables = net.init(jax.random.key(0), jnp.zeros((1, 5)), jnp.zeros((1, 2)))
    assert set(variables["params"]) == {"MLPDropoutTrunk_0", "Dense_0"}
    assert len(variables["params"]["MLPDropoutTrunk_0"]) == 3  # odd depth is fine for "mlp"
    assert net.apply(variables, jnp.ones((6, 5)), jnp.ones((6, 2))).shape == (6,)


@pytest.mark.parametrize("kwargs, field", [({"layers": "transformer"}, "layers"),
                                           ({"layers": "mlp", "norm": "layer"}, "norm"),
                                           ({"layers": "mlp", "depth": 0}, "depth")])
def test_bad_trunk_choice_names_field(kwargs, field):
    from ibc_jax.errors import UserError

    with pytest.raises(UserError, match=f"network.{field}"):
        NetworkConfig(**kwargs)


@pytest.mark.parametrize("norm", ["layer", "batch"])
def test_normalisation_variants_run(norm):
    net = MSEMLP(3, NetworkConfig(width=8, depth=2, norm=norm, dropout_rate=0.1))
    variables = net.init(jax.random.key(0), jnp.zeros((4, 5)))
    assert ("batch_stats" in variables) == (norm == "batch")
    out = net.apply(variables, jnp.ones((4, 5)))
    assert out.shape == (4, 3) and np.all(np.isfinite(out))


def test_dropout_only_in_training():
    net = MSEMLP(1, NetworkConfig(width=32, depth=2, dropout_rate=0.5))
    x = jnp.ones((2, 3))
    variables = net.init(jax.random.key(0), x)
    eval_a, eval_b = net.apply(variables, x), net.apply(variables, x)
    np.testing.assert_array_equal(eval_a, eval_b)
    train = net.apply(variables, x, train=True, rngs={"dropout": jax.random.key(1)})
    assert not np.allclose(train, eval_a)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"depth": 3}, "depth"), ({"norm": "group"}, "norm"), ({"width": 0}, "width"),
     ({"dropout_rate": 1.0}, "dropout_rate"), ({"kernel_init": "he"}, "kernel_init")],
)
def test_bad_network_config_names_field(kwargs, field):
    from ibc_jax.errors import UserError

    with pytest.raises(UserError, match=f"network.{field}"):
        NetworkConfig(**kwargs)


def test_a_trunk_too_large_for_memory_is_refused_naming_width_and_depth():
    from ibc_jax.networks import MAX_PARAM_BYTES

    big = NetworkConfig(width=2048, depth=8)  # the original's "best" configs: accepted
    assert 4 * big.min_parameters() < MAX_PARAM_BYTES
    # The estimate is a lower bound of the parameters flax creates (input width 1).
    params = EnergyMLP(NetworkConfig(width=24, depth=4)).init(
        jax.random.key(0), jnp.zeros((1, 0)), jnp.zeros((1, 1)))
    count = sum(x.size for x in jax.tree_util.tree_leaves(params))
    assert count == NetworkConfig(width=24, depth=4).min_parameters()
    mlp = EnergyMLP(NetworkConfig(width=24, depth=3, layers="mlp")).init(
        jax.random.key(0), jnp.zeros((1, 0)), jnp.zeros((1, 1)))
    assert sum(x.size for x in jax.tree_util.tree_leaves(mlp)) == NetworkConfig(
        width=24, depth=3, layers="mlp").min_parameters()
    with pytest.raises(UserError, match=r"network.width = 16384 with network.depth = 2 needs at "
                                        r"least 536,952,833 parameters \(2.0 GiB as float32\)"):
        NetworkConfig(width=16384, depth=2)
