"""The classic IBC picture on a 1-D bimodal map: y = +x or −x with equal probability.

    python -m experiments.demo_bimodal --steps 1500 --out experiments/results/bimodal.png

Trains an implicit (energy + Langevin) and an explicit (MSE) policy on the same data, prints the
fraction of predictions that land on either branch, and plots both policies and the energy
landscape.
"""

from __future__ import annotations

import jax
import numpy as np
from absl import flags

from ibc_jax import cli
from ibc_jax.agents import IBCAgent, IBCConfig, InferenceConfig, MSEAgent, MSEConfig, NetworkConfig
from ibc_jax.io import atomic_write
from ibc_jax.normalizers import fit_normalization
from ibc_jax.samplers import LangevinConfig
from ibc_jax.training import TrainConfig, train

FLAGS = flags.FLAGS


def define_flags() -> None:
    flags.DEFINE_integer("steps", 1500, "Training steps for each model.")
    flags.DEFINE_integer("seed", 0, "PRNG seed.")
    flags.DEFINE_string("out", "experiments/results/bimodal.png", "Where to save the plot.")


def main(argv):
    del argv
    rng = np.random.default_rng(FLAGS.seed)
    x = rng.uniform(-1, 1, (8192, 1)).astype(np.float32)
    y = (x * rng.choice([-1.0, 1.0], x.shape)).astype(np.float32)
    data = {"observation": x, "action": y}
    cfg = TrainConfig(num_steps=FLAGS.steps, batch_size=256, seed=FLAGS.seed, log_every=100,
                      checkpoint_every=0)
    ibc = IBCAgent(IBCConfig(network=NetworkConfig(128, 2), num_counter_examples=16,
                             langevin=LangevinConfig(num_iterations=20),
                             inference=InferenceConfig(num_action_samples=256)), 1, 1)
    mse = MSEAgent(MSEConfig(network=NetworkConfig(128, 2, dropout_rate=0.0)), 1, 1)
    states = {}
    for name, agent in (("IBC", ibc), ("MSE", mse)):
        norm = fit_normalization(x, y, -1.0, 1.0, action_norm=agent.action_norm)
        print(f"training {name} for {FLAGS.steps} steps")
        states[name], _ = train(agent, agent.init(jax.random.key(FLAGS.seed), norm), data, cfg)

    grid = np.linspace(-0.95, 0.95, 200, dtype=np.float32)[:, None]
    keys = jax.random.split(jax.random.key(FLAGS.seed + 1), len(grid))
    preds = {
        "IBC": np.asarray(jax.jit(jax.vmap(lambda o, k: ibc.act(states["IBC"], o, k)))(grid, keys)),
        "MSE": np.asarray(jax.jit(mse.act)(states["MSE"], grid)),
    }
    away = np.abs(grid[:, 0]) > 0.2
    for name, pred in preds.items():
        near = np.minimum(np.abs(pred - grid), np.abs(pred + grid))[away, 0] < 0.1
        plus = (np.abs(pred - grid)[away, 0] < 0.1).mean()
        print(f"{name}: {near.mean():6.1%} of predictions within 0.1 of a branch "
              f"({plus:.0%} on y = +x), for |x| > 0.2")

    try:
        import matplotlib
    except ImportError:  # the library alone (`pip install ibc-jax`): numbers, no picture
        print("no plot: matplotlib is not installed (pip install 'ibc-jax[experiments]')")
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ys = np.linspace(-1, 1, 200, dtype=np.float32)
    ox, oy = np.meshgrid(grid[:, 0], ys)
    norm = states["IBC"].normalization
    energies, _ = ibc.energies(states["IBC"].variables(), norm.obs.normalize(ox.reshape(-1, 1)),
                               norm.act.normalize(oy.reshape(-1, 1, 1)))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].imshow(np.asarray(energies).reshape(ox.shape), origin="lower", extent=(-0.95, 0.95, -1, 1),
                   aspect="auto", cmap="viridis")
    axes[0].set(title="IBC energy E(x, y) (dark = low)", xlabel="x", ylabel="y")
    axes[1].scatter(x[:2000, 0], y[:2000, 0], s=1, c="lightgray", label="data")
    for name, pred in preds.items():
        axes[1].plot(grid[:, 0], pred[:, 0], ".", ms=3, label=name)
    axes[1].set(title="policies", xlabel="x", ylabel="y")
    axes[1].legend()
    atomic_write(FLAGS.out, lambda f: fig.savefig(f, format="png", dpi=100, bbox_inches="tight"),
                 binary=True)
    print(f"plot written to {FLAGS.out}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
