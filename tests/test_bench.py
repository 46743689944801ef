"""The core benchmark's FLOP counts, held against XLA's own cost analysis of the compiled
programs, and its kernels' figures (timings themselves are not asserted)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import bench_core
from ibc_jax.agents import IBCAgent, IBCConfig, MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.training import make_train_chunk

W = bench_core.WIDTH


def _xla_flops(fn, *args) -> float:
    """FLOPs of `fn(*args)` as XLA counts them in the compiled program (no loop inside: XLA
    counts a loop's body once). Skips where the compiler hands the matmuls to a library call
    (its cost analysis counts no FLOPs for those), so the count cannot be checked there."""
    compiled = jax.jit(fn).lower(*args).compile()
    if " dot(" not in compiled.as_text():
        pytest.skip("this XLA build compiles the matmuls to library calls, which its cost "
                    "analysis does not count")
    cost = compiled.cost_analysis()
    return float((cost[0] if isinstance(cost, list) else cost)["flops"])


def test_trunk_flops_by_hand():
    w = W
    assert bench_core.trunk_forward_flops(18, 1) == 2 * (18 * w + 2 * w * w + w)
    assert bench_core.trunk_forward_flops(18, 1, "mlp") == 2 * (18 * w + w * w + w)


def test_dfo_inference_kernel_reports_consistent_figures():
    r = bench_core.bench_dfo_inference(batch=2, repeats=1)
    assert r["name"] == "dfo_inference_b2" and r["samples"] == 512 and r["iterations"] == 3
    assert r["seconds_per_call"] > 0 and np.isclose(r["ms_per_action"], 1e3 * r["seconds_per_call"] / 2)
    flops = 2 * 512 * 4 * bench_core.trunk_forward_flops(18, 1, "mlp")
    assert np.isclose(r["gflops"], flops / r["seconds_per_call"] / 1e9)


def test_warm_started_inference_kernel_counts_its_own_samples_and_iterations():
    warm = bench_core.WarmStartConfig(num_warm_samples=4, num_uniform_samples=2, num_iterations=3)
    r = bench_core.bench_langevin_inference(batch=2, repeats=1, warm=warm)
    assert r["name"] == "langevin_inference_warm_b2"
    assert (r["samples"], r["iterations"]) == (6, 3)
    flops = 2 * 6 * (3 * bench_core.langevin_step_flops(34) + bench_core.trunk_forward_flops(34, 1))
    assert np.isclose(r["gflops"], flops / r["seconds_per_call"] / 1e9)


@pytest.mark.parametrize("depth, obs_dim", [(2, 16), (2, 32), (4, 16)])
def test_a_langevin_step_costs_what_xla_computes_for_the_action_gradient(depth, obs_dim):
    # XLA's count of three gradient steps less one (the variables an argument, as in the
    # sampler's loop: what does not change from step to step is computed once) over two.
    assert bench_core.langevin_step_flops(34) == 4 * 34 * W + 4 * W * W
    agent = IBCAgent(IBCConfig(network=NetworkConfig(W, depth)), obs_dim, 2)
    state = agent.init(jax.random.key(0), bench_core.normalization(obs_dim, 2, "minmax"))

    def steps(k):
        def run(variables, obs, actions):
            for _ in range(k):
                actions = actions - 0.01 * jax.grad(
                    lambda a: agent.energy_fn(variables)(obs, a).sum())(actions)
            return actions
        return run

    args = (state.variables(), jnp.zeros(obs_dim), jnp.zeros((64, 2)))
    per_step = (_xla_flops(steps(3), *args) - _xla_flops(steps(1), *args)) / 2
    model = 64 * bench_core.langevin_step_flops(obs_dim + 2, depth)
    assert model == pytest.approx(per_step, rel=0.05)   # XLA's adds the element-wise work
    if depth == bench_core.DEPTH:  # about half of a forward and a full backward (textbook)
        assert per_step < 0.6 * 64 * 2 * bench_core.trunk_forward_flops(obs_dim + 2, 1)


def _train_step_flops(agent, action_norm, batch=64):
    state = agent.init(jax.random.key(0), bench_core.normalization(16, 2, action_norm),
                       num_examples=256)
    data = {"observation": jnp.zeros((256, 16)), "action": jnp.zeros((256, 2))}
    # One step (a scan of length 1: its body once); without Langevin negatives, no inner loop.
    return _xla_flops(make_train_chunk(agent, batch, 1), state, data, jax.random.key(1))


def test_the_train_step_passes_are_what_xla_computes():
    n = 8
    fwd_resnet = bench_core.trunk_forward_flops(18, 1)
    uniform = dict(num_counter_examples=n, fraction_langevin=0.0)
    with_penalty = IBCAgent(IBCConfig(network=NetworkConfig(W, 2), **uniform), 16, 2)
    passes = bench_core.TRAIN_PASSES + bench_core.GRADIENT_PENALTY_PASSES
    assert _train_step_flops(with_penalty, "minmax") == pytest.approx(
        64 * (n + 1) * passes * fwd_resnet, rel=0.1)
    dfo = IBCAgent(IBCConfig(network=NetworkConfig(W, 2, layers="mlp"), gradient_penalty=None,
                             **uniform), 16, 2)
    assert _train_step_flops(dfo, "minmax") == pytest.approx(
        64 * (n + 1) * bench_core.TRAIN_PASSES * bench_core.trunk_forward_flops(18, 1, "mlp"),
        rel=0.1)
    mse = MSEAgent(MSEConfig(network=NetworkConfig(W, 2)), 16, 2)
    assert _train_step_flops(mse, "standard") == pytest.approx(
        64 * bench_core.TRAIN_PASSES * bench_core.trunk_forward_flops(16, 2), rel=0.1)


def test_the_live_bench_steps_the_default_ensemble_and_orders_its_percentiles():
    from experiments import bench_live

    r = bench_live.time_steps(200)
    assert r["steps"] == 200 and r["where_members"] == 2       # the `run` schedule's model
    assert 0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert bench_live.time_steps(50, where_members=3)["where_members"] == 3
