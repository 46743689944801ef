"""Explicit (MSE) BC on the N-D particle task (original: 256 × 2, dropout 0.1, 50 k steps).

`cpu` schedule: batch 512 (MSE is cheap), 15 k steps, 50 evaluation episodes.
"""

from experiments.configs.particle_common import (
    apply_cpu_schedule,
    apply_tiny_schedule,
    particle_base,
)


def get_config(schedule=None):
    c = particle_base(schedule, "mse")
    c.network.width, c.network.depth, c.network.dropout_rate = 256, 2, 0.1
    c.train.num_steps = 50_000
    c.eval.num_episodes = 20
    if c.schedule == "cpu":
        apply_cpu_schedule(c, num_steps=15_000)
        c.eval.num_episodes = 50
    elif c.schedule == "tiny":
        apply_tiny_schedule(c)
    return c
