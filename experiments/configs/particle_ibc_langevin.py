"""IBC with Langevin counter-examples on the N-D particle task (original: 256 × 2, 100 k steps).

`cpu` schedule (10 k steps of batch 256 on 2 CPU cores; docs/particle.md has the measured wall
time and success):

* short-run training chains: 10 Langevin iterations whose step size (1.0 → 1e-5, power 2) and
  noise scale (0.3) give the same summed drift and injected noise as the original 100-iteration
  chain (0.1 → 1e-5, noise 1.0); the per-step clip is widened to match (0.5);
* a quarter of the chains start near the expert action (N(0, 0.1²) in normalised units), the
  rest uniform;
* learning-rate decay 0.99 every 400 steps (the DFO `cpu` schedule's faster decay, every 25
  steps, measured worse here);
* acting with an exponential moving average of the parameters (decay 0.999): batch 256 and the
  average each lifted the weaker training seed from 58 % to 88 % / 82 %;
* inference: 256 uniform samples × 50 iterations on an episode's first step, then warm-started
  chains (64 around the previous action + 64 uniform, 10 iterations) — 10× fewer gradient
  evaluations per step at the same success.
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
        apply_cpu_schedule(c, num_steps=10_000)
        c.train.batch_size = 256
        c.optimizer.ema_decay = 0.999  # act with the parameters' moving average
        c.optimizer.decay_steps = 400  # decay every 25 (the DFO `cpu` schedule's) measured worse
        c.langevin.update(num_iterations=10, stepsize_init=1.0, noise_scale=0.3,
                          delta_action_clip=0.5)
        c.chains.fraction_near_expert = 0.25
        c.inference.num_action_samples = 256
        c.inference.langevin_num_iterations = 50
        c.inference.warm_start.update(enabled=True, num_warm_samples=64, num_uniform_samples=64,
                                      num_iterations=10, stepsize_init=1.0)
        c.eval.num_episodes = 100
    elif c.schedule == "tiny":
        apply_tiny_schedule(c)
    return c
