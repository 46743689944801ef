"""IBC with Langevin counter-examples on the N-D particle task (original: 256 × 2, 100 k steps).

`cpu` schedule (sized for ~30 min on 2 CPU cores, ~14 steps/s): batch 128, 10 training Langevin
iterations, learning-rate decay every 400 steps (the original's decay per *sample* at a quarter of
its batch), 24 k steps; inference with 256 samples and 50 Langevin iterations. See
docs/particle.md for the measured wall time and success.
"""

from experiments.configs.particle_common import (
    apply_cpu_schedule,
    apply_tiny_schedule,
    particle_base,
)


def get_config(schedule=None):
    c = particle_base(schedule, "ibc")
    c.network.width, c.network.depth, c.network.dropout_rate = 256, 2, 0.0
    c.ibc.num_counter_examples = 8
    c.ibc.fraction_langevin = 1.0
    c.langevin.num_iterations = 100
    c.inference.num_action_samples = 512
    c.inference.langevin_num_iterations = 0  # = training (100)
    c.eval.num_episodes = 20
    if c.schedule == "cpu":
        apply_cpu_schedule(c, num_steps=24_000)
        c.train.batch_size = 128
        c.optimizer.decay_steps = 400
        c.langevin.num_iterations = 10
        c.inference.num_action_samples = 256
        c.inference.langevin_num_iterations = 50
        c.eval.num_episodes = 50
    elif c.schedule == "tiny":
        apply_tiny_schedule(c)
    return c
