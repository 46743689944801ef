"""IBC with uniform counter-examples and DFO inference on the N-D particle task.

Mirrors the original `configs/particle/mlp_ebm_dfo.gin`: 'MLPDropout' energy network 256 × 2
(no ResNet), 8 counter-examples drawn uniformly in the action sampling bounds (no Langevin in
training), no gradient penalty, inference by DFO (512 uniform samples, 3 resample-and-perturb
iterations, noise 0.33 halved each time), batch 512, Adam 1e-3 × 0.99 per 100 steps, 100 k steps.

Training needs only forward/backward passes over 9 candidates per example (no MCMC), so it runs
at CPU speed. The `cpu` schedule is the original with 10 k steps, the learning rate decayed
×0.99 every 25 steps instead of 100 (the original's curve compressed 4×: at 10 k steps it is
where the original is at 40 k, 1.8e-5), and 100 evaluation episodes. See docs/particle.md for
the measured success and wall time.
"""

from experiments.configs.particle_common import (
    apply_cpu_schedule,
    apply_tiny_schedule,
    particle_base,
)


def get_config(schedule=None):
    c = particle_base(schedule, "ibc")
    c.network.width, c.network.depth, c.network.dropout_rate = 256, 2, 0.0
    c.network.layers = "mlp"
    c.ibc.num_counter_examples = 8
    c.ibc.fraction_langevin = 0.0
    c.ibc.fraction_dfo = 0.0
    c.gradient_penalty.enabled = False
    c.inference.sampler = "dfo"
    c.inference.num_action_samples = 512
    c.eval.num_episodes = 20
    if c.schedule == "cpu":
        apply_cpu_schedule(c, num_steps=10_000)
        c.optimizer.decay_steps = 25
        c.eval.num_episodes = 100
    elif c.schedule == "tiny":
        apply_tiny_schedule(c)
    return c
