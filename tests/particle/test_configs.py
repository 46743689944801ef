"""The particle configs carry the original gin values (shared/reference/ibc_original.md and the
original `configs/particle/*.gin`) and every schedule builds an agent."""

import pytest

from experiments.configs import (
    particle_ibc_best,
    particle_ibc_dfo,
    particle_ibc_langevin,
    particle_mse,
    particle_mse_best,
)
from ibc_jax import configs

ALL = (particle_ibc_langevin, particle_ibc_best, particle_ibc_dfo, particle_mse, particle_mse_best)


def test_langevin_configs_are_the_original():
    for module, width in ((particle_ibc_langevin, 256), (particle_ibc_best, 2048)):
        c = module.get_config()
        assert (c.network.width, c.network.depth, c.network.dropout_rate) == (width, 2, 0.0)
        assert c.network.layers == "resnet" and c.gradient_penalty.enabled
        assert (c.train.batch_size, c.train.num_steps, c.ibc.num_counter_examples) == (512, 100_000, 8)
        assert c.ibc.fraction_langevin == 1.0 and c.langevin.num_iterations == 100
        assert (c.inference.sampler, c.inference.num_action_samples) == ("langevin", 512)
        assert c.data.sequence_length == 2 and c.optimizer.decay_steps == 100


def test_dfo_config_is_the_original_mlp_ebm_dfo_gin():
    c = particle_ibc_dfo.get_config()
    assert (c.network.layers, c.network.width, c.network.depth) == ("mlp", 256, 2)
    assert c.ibc.fraction_langevin == 0.0 and c.ibc.fraction_dfo == 0.0  # uniform negatives
    assert c.ibc.num_counter_examples == 8 and not c.gradient_penalty.enabled
    assert (c.inference.sampler, c.inference.num_action_samples) == ("dfo", 512)
    assert (c.dfo.num_iterations, c.dfo.noise_scale, c.dfo.noise_shrink) == (3, 0.33, 0.5)
    assert (c.train.batch_size, c.train.num_steps, c.eval.num_episodes) == (512, 100_000, 20)
    agent = configs.make_agent(c, 16, 2)
    assert agent.config.counter_example_split() == (0, 0, 8)
    assert agent.config.gradient_penalty is None and agent.config.inference.sampler == "dfo"


def test_mse_configs_are_the_original():
    for module, width in ((particle_mse, 256), (particle_mse_best, 2048)):
        c = module.get_config()
        assert c.agent == "mse" and (c.network.width, c.network.dropout_rate) == (width, 0.1)
        assert (c.train.batch_size, c.train.num_steps) == (512, 50_000)


@pytest.mark.parametrize("module", ALL, ids=lambda m: m.__name__.rsplit(".", 1)[-1])
@pytest.mark.parametrize("schedule", ["original", "cpu", "tiny"])
def test_every_schedule_builds_an_agent(module, schedule):
    c = module.get_config(schedule)
    agent = configs.make_agent(c, 8 * c.data.dim, c.data.dim)
    assert agent.act_dim == c.data.dim and configs.make_train_config(c).num_steps == c.train.num_steps


def test_unknown_schedule_is_refused():
    with pytest.raises(ValueError, match="schedule"):
        particle_ibc_dfo.get_config("gpu")


def test_langevin_cpu_schedule_uses_matched_short_run_chains_and_warm_start():
    """The `cpu` Langevin chains drift and diffuse as much in 10 iterations as the original's
    100 (within 10 %); a quarter start near the expert; closed-loop inference is warm-started."""
    from experiments.configs import particle_ibc_langevin
    from tests.test_ibc_chains import schedule_moments

    cpu = configs.make_agent(particle_ibc_langevin.get_config("cpu"), 16, 2).config
    original = configs.make_agent(particle_ibc_langevin.get_config("original"), 16, 2).config
    assert cpu.langevin.num_iterations == 10 and original.langevin.num_iterations == 100
    (drift, noise), (ref_drift, ref_noise) = map(schedule_moments,
                                                  (cpu.langevin, original.langevin))
    assert abs(drift / ref_drift - 1) < 0.1 and abs(noise / ref_noise - 1) < 0.1
    assert cpu.chains.fraction_near_expert == 0.25 and not cpu.chains.persistent
    assert cpu.inference.warm_start is not None and original.inference.warm_start is None
    assert original.chains.fraction_near_expert == 0.0
