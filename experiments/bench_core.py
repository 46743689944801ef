"""Core benchmark: Langevin and DFO inference latency, IBC (Langevin / DFO) and MSE train steps/s,
against the machine's matmul rate.

    python -m experiments.bench_core --out experiments/results/bench_core.json

Each kernel's achieved GFLOP/s is its dense FLOPs divided by its median wall time, printed with
its ratio to the matmul rate (`matmul_rate`: the best dense f32 matmul throughput measured
here, one call at a time and as a chain of dependent matmuls at the trunk's shape in one
program). The FLOPs are those the compiled program does, not a textbook count: a Langevin step
needs the energy's gradient with respect to the action only, which costs about one forward
pass (`langevin_step_flops`), and the gradient penalty adds about 3× a forward pass to
InfoNCE's 3×. tests/test_bench.py holds every count against XLA's own cost analysis.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import flags

from ibc_jax import cli, devices
from ibc_jax.agents import (
    ChainConfig,
    IBCAgent,
    IBCConfig,
    InferenceConfig,
    MSEAgent,
    MSEConfig,
    NetworkConfig,
    WarmStartConfig,
)
from ibc_jax.io import atomic_json
from ibc_jax.normalizers import fit_normalization
from ibc_jax.samplers import DFOConfig, LangevinConfig
from ibc_jax.training import make_train_chunk

WIDTH, DEPTH = 256, 2
WARM_START = WarmStartConfig(num_warm_samples=64, num_uniform_samples=64, num_iterations=10,
                             stepsize_init=1.0)


def timed(fn, repeats: int) -> float:
    """Median seconds of `fn()` (blocked until ready) after one warm-up call (compilation)."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def matmul_rate(repeats: int) -> float:
    """The best dense f32 matmul throughput, GFLOP/s: square matmuls of 512–2048 one call at a
    time, and chains of dependent `[4096, WIDTH] × [WIDTH, WIDTH]` and `[1024, 1024] ×
    [1024, 1024]` matmuls in one jitted scan (the trunk's shape, no dispatch between them)."""
    best = 0.0
    for n in (512, 1024, 2048):
        a = jax.random.normal(jax.random.key(0), (n, n))
        b = jax.random.normal(jax.random.key(1), (n, n))
        f = jax.jit(lambda x, y: x @ y)
        best = max(best, 2 * n**3 / timed(lambda f=f, a=a, b=b: f(a, b), repeats) / 1e9)
    for m, k in ((4096, WIDTH), (1024, 1024)):
        steps = max(4, int(4e9 / (2 * m * k * k)))
        x = jax.random.normal(jax.random.key(2), (m, k))
        w = jax.random.normal(jax.random.key(3), (k, k)) / np.sqrt(k)  # keeps the chain finite
        chain = jax.jit(lambda x, w, steps=steps: jax.lax.scan(
            lambda c, _: (c @ w, None), x, None, length=steps)[0])
        seconds = timed(lambda chain=chain, x=x, w=w: chain(x, w), repeats)
        best = max(best, steps * 2 * m * k * k / seconds / 1e9)
    return best


def trunk_forward_flops(in_dim: int, out_dim: int, layers: str = "resnet") -> int:
    """Dense FLOPs of one sample through the trunk and the head: ResNet = Dense(width) + depth
    width² layers; MLP = depth layers, the first from the input."""
    hidden = DEPTH if layers == "resnet" else DEPTH - 1
    return 2 * (in_dim * WIDTH + hidden * WIDTH * WIDTH + WIDTH * out_dim)


def langevin_step_flops(in_dim: int, depth: int = DEPTH) -> int:
    """Dense FLOPs of one Langevin step for one sample (ResNet trunk): the energy's gradient with
    respect to the action (some of the `in_dim` inputs). Forward: the first layer and
    every square layer but the last (the last one's output meets only the head, whose gradient
    is one vector for every sample, taken through the last layer once per call, outside the
    loop); backward: those square layers again and the first layer (XLA takes it to every
    input, then keeps the action's). About one forward pass, not a forward and a full backward.
    """
    return 4 * in_dim * WIDTH + 4 * (depth - 1) * WIDTH * WIDTH


# Dense FLOPs of a train step per example (for IBC per candidate: the example and its
# counter-examples), in forward passes: the loss forward and backward into the weights 3×; the
# gradient penalty (its action gradient, differentiated again into the weights) 3× more.
TRAIN_PASSES, GRADIENT_PENALTY_PASSES = 3, 3


def normalization(obs_dim: int, act_dim: int, action_norm: str):
    rng = np.random.default_rng(0)
    return fit_normalization(rng.normal(size=(1024, obs_dim)), rng.uniform(-1, 1, (1024, act_dim)),
                             -1.0, 1.0, action_norm=action_norm)


def bench_langevin_inference(batch: int, repeats: int, warm: WarmStartConfig | None = None) -> dict:
    """Cold: 512 uniform samples × 100 Langevin iterations. `warm`: a closed-loop step after the
    first, its chains started around the previous action (`WarmStartConfig`)."""
    obs_dim, act_dim, samples, iters = 32, 2, 512, 100
    agent = IBCAgent(IBCConfig(network=NetworkConfig(WIDTH, DEPTH), langevin=LangevinConfig(iters),
                               inference=InferenceConfig(num_action_samples=samples,
                                                         warm_start=warm)),
                     obs_dim, act_dim)
    state = agent.init(jax.random.key(0), normalization(obs_dim, act_dim, "minmax"))
    act = jax.jit(agent.act)
    obs = jax.random.normal(jax.random.key(1), (batch, obs_dim))
    previous = None if warm is None else jnp.zeros((batch, act_dim))
    seconds = timed(lambda: act(state, obs, jax.random.key(2), previous), repeats)
    if warm is not None:
        samples, iters = warm.num_warm_samples + warm.num_uniform_samples, warm.num_iterations
    # Each iteration the action gradient, then one final forward for the energies.
    flops = batch * samples * (iters * langevin_step_flops(obs_dim + act_dim)
                               + trunk_forward_flops(obs_dim + act_dim, 1))
    name = f"langevin_inference_{'warm_' if warm else ''}b{batch}"
    return {"name": name, "batch": batch, "samples": samples,
            "iterations": iters, "seconds_per_call": seconds,
            "ms_per_action": 1e3 * seconds / batch, "gflops": flops / seconds / 1e9}


def bench_dfo_inference(batch: int, repeats: int) -> dict:
    """The particle DFO config's policy: 512 uniform samples, 3 DFO iterations, MLP trunk."""
    obs_dim, act_dim, samples, iters = 16, 2, 512, 3
    agent = IBCAgent(IBCConfig(network=NetworkConfig(WIDTH, DEPTH, layers="mlp"),
                               dfo=DFOConfig(num_iterations=iters),
                               inference=InferenceConfig(num_action_samples=samples, sampler="dfo")),
                     obs_dim, act_dim)
    state = agent.init(jax.random.key(0), normalization(obs_dim, act_dim, "minmax"))
    act = jax.jit(agent.act)
    obs = jax.random.normal(jax.random.key(1), (batch, obs_dim))
    seconds = timed(lambda: act(state, obs, jax.random.key(2)), repeats)
    flops = batch * samples * (iters + 1) * trunk_forward_flops(obs_dim + act_dim, 1, "mlp")
    return {"name": f"dfo_inference_b{batch}", "batch": batch, "samples": samples,
            "iterations": iters, "seconds_per_call": seconds,
            "ms_per_action": 1e3 * seconds / batch, "gflops": flops / seconds / 1e9}


def bench_train(agent, obs_dim: int, act_dim: int, action_norm: str, flops_per_step: float,
                name: str, repeats: int, steps: int) -> dict:
    state = agent.init(jax.random.key(0), normalization(obs_dim, act_dim, action_norm),
                       num_examples=4096)
    rng = np.random.default_rng(1)
    data = {"observation": jnp.asarray(rng.normal(size=(4096, obs_dim)), jnp.float32),
            "action": jnp.asarray(rng.uniform(-1, 1, (4096, act_dim)), jnp.float32)}
    chunk = make_train_chunk(agent, 512, steps)
    holder = {"state": state}

    def run():
        holder["state"], metrics, _ = chunk(holder["state"], data, jax.random.key(0))
        return metrics

    seconds = timed(run, repeats) / steps
    return {"name": name, "batch": 512, "steps_per_second": 1.0 / seconds,
            "gflops": flops_per_step / seconds / 1e9}


def define_flags() -> None:
    """Defined only when run as a script (tests import this module next to other scripts)."""
    flags.DEFINE_string("out", "experiments/results/bench_core.json", "Where to write the figures.")
    flags.DEFINE_integer("repeats", 5, "Timed repetitions per kernel (median reported).")
    flags.DEFINE_integer("train_steps", 3, "Train steps per timed repetition.")


def main(argv):
    del argv
    f = flags.FLAGS
    repeats = f.repeats
    rate = matmul_rate(repeats)
    results = [bench_langevin_inference(1, repeats), bench_langevin_inference(64, repeats),
               bench_langevin_inference(64, repeats, WARM_START),
               bench_dfo_inference(1, repeats), bench_dfo_inference(64, repeats)]

    # The original 2-D particle setup: observation = 2 frames × (pos, vel, goal 1, goal 2) × 2-D.
    obs_dim, act_dim, batch, negatives, iters = 16, 2, 512, 8, 100
    ibc = IBCAgent(IBCConfig(network=NetworkConfig(WIDTH, DEPTH), num_counter_examples=negatives,
                             langevin=LangevinConfig(iters)), obs_dim, act_dim)
    fwd = trunk_forward_flops(obs_dim + act_dim, 1)
    step = langevin_step_flops(obs_dim + act_dim)
    passes = TRAIN_PASSES + GRADIENT_PENALTY_PASSES
    # The Langevin negatives' steps, then InfoNCE and the gradient penalty on the N + 1.
    ibc_flops = batch * (negatives * iters * step + (negatives + 1) * passes * fwd)
    results.append(bench_train(ibc, obs_dim, act_dim, "minmax", ibc_flops,
                               "ibc_train_step_particle", repeats, f.train_steps))
    # The CPU Langevin config: short-run chains (10 iterations, schedule tuned to 10), and the
    # same with persistent chains (one buffer row per training example).
    short = LangevinConfig(10, stepsize_init=1.0, noise_scale=0.3, delta_action_clip=0.5)
    short_flops = batch * (negatives * 10 * step + (negatives + 1) * passes * fwd)
    for name, chains in (("ibc_shortrun_train_step", ChainConfig()),
                         ("ibc_persistent_train_step", ChainConfig(persistent=True))):
        agent = IBCAgent(IBCConfig(network=NetworkConfig(WIDTH, DEPTH),
                                   num_counter_examples=negatives, langevin=short, chains=chains),
                         obs_dim, act_dim)
        results.append(bench_train(agent, obs_dim, act_dim, "minmax", short_flops,
                                   f"{name}_particle", repeats, 10 * f.train_steps))
    # The original DFO particle config: 8 uniform negatives, no gradient penalty, MLP trunk;
    # InfoNCE forward + full backward (3×) on the 9 candidates.
    dfo = IBCAgent(IBCConfig(network=NetworkConfig(WIDTH, DEPTH, layers="mlp"),
                             num_counter_examples=negatives, fraction_langevin=0.0,
                             gradient_penalty=None), obs_dim, act_dim)
    dfo_flops = batch * trunk_forward_flops(obs_dim + act_dim, 1, "mlp") * (negatives + 1) * 3
    results.append(bench_train(dfo, obs_dim, act_dim, "minmax", dfo_flops,
                               "ibc_dfo_train_step_particle", repeats, 20 * f.train_steps))
    mse = MSEAgent(MSEConfig(network=NetworkConfig(WIDTH, DEPTH, dropout_rate=0.1)), obs_dim,
                   act_dim)
    mse_flops = batch * TRAIN_PASSES * trunk_forward_flops(obs_dim, act_dim)
    results.append(bench_train(mse, obs_dim, act_dim, "standard", mse_flops,
                               "mse_train_step_particle", repeats, 50 * f.train_steps))

    print(f"\nDevice: {jax.devices()[0].device_kind} ({jax.default_backend()}), "
          f"{os.cpu_count()} CPU cores ({devices.cpu_model()}); dense f32 matmul rate {rate:.1f} "
          "GFLOP/s\n")
    print(f"{'kernel':36s} {'figure':>20s} {'GFLOP/s':>9s} {'of matmul':>10s}")
    for r in results:
        r["fraction_of_matmul"] = r["gflops"] / rate
        figure = (f"{r['ms_per_action']:.2f} ms/action" if "ms_per_action" in r
                  else f"{r['steps_per_second']:.2f} steps/s")
        print(f"{r['name']:36s} {figure:>20s} {r['gflops']:9.1f} {r['fraction_of_matmul']:10.1%}")
    report = {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
              "cpu_count": os.cpu_count(), "cpu_model": devices.cpu_model(),
              "machine": platform.machine(),
              "jax_version": jax.__version__, "matmul_rate_gflops": rate, "kernels": results}
    atomic_json(f.out, report)
    print(f"\nwritten {f.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
