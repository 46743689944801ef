"""ml_collections configs → validated agents."""

import pytest

from ibc_jax.agents import IBCAgent, MSEAgent
from ibc_jax.configs import base_config, make_agent, make_train_config


def test_base_config_is_the_original_particle_ibc():
    agent = make_agent(base_config(), obs_dim=8, act_dim=2)
    assert isinstance(agent, IBCAgent)
    cfg = agent.config
    assert (cfg.network.width, cfg.network.depth, cfg.num_counter_examples) == (256, 2, 8)
    assert cfg.langevin.num_iterations == 100 and cfg.inference.num_action_samples == 512
    assert cfg.gradient_penalty.margin == 1.0 and cfg.optimizer.learning_rate == 1e-3
    assert make_train_config(base_config()).batch_size == 512


def test_overrides_reach_the_agent():
    c = base_config()
    c.inference.langevin_num_iterations = 7
    c.inference.optimize_again = True
    c.gradient_penalty.enabled = False
    agent = make_agent(c, 4, 1)
    assert agent.config.inference.langevin.num_iterations == 7
    assert agent.config.inference.langevin.optimize_again
    assert not agent.config.langevin.optimize_again  # training chains never run twice
    assert agent.config.gradient_penalty is None
    c.agent = "mse"
    assert isinstance(make_agent(c, 4, 1), MSEAgent)


def test_bad_values_name_the_field():
    c = base_config()
    c.agent = "gan"
    with pytest.raises(ValueError, match="config.agent"):
        make_agent(c, 4, 1)
    c = base_config()
    c.langevin.num_iterations = 0
    with pytest.raises(ValueError, match="num_iterations"):
        make_agent(c, 4, 1)
    c = base_config()
    c.network.unknown = 3
    with pytest.raises(ValueError, match="unknown"):
        make_agent(c, 4, 1)
