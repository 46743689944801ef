"""The core benchmark's FLOP model and one of its kernels (timings themselves are not asserted)."""

import numpy as np

from experiments import bench_core


def test_trunk_flops_by_hand():
    w = bench_core.WIDTH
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
    flops = 2 * 6 * (2 * 3 + 1) * bench_core.trunk_forward_flops(34, 1)
    assert np.isclose(r["gflops"], flops / r["seconds_per_call"] / 1e9)


def test_the_live_bench_steps_the_default_ensemble_and_orders_its_percentiles():
    from experiments import bench_live

    r = bench_live.time_steps(200)
    assert r["steps"] == 200 and r["where_members"] == 2       # the `run` schedule's model
    assert 0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert bench_live.time_steps(50, where_members=3)["where_members"] == 3
