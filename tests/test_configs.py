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


def test_validation_errors_are_user_errors_naming_the_field():
    from ibc_jax.errors import UserError

    for section, field, value in (("network", "depth", 3), ("optimizer", "learning_rate", 0.0),
                                  ("ibc", "temperature", 0.0), ("dfo", "noise_shrink", 2.0),
                                  ("train", "log_every", 0), ("gradient_penalty", "norm", "3")):
        c = base_config()
        c[section][field] = value
        with pytest.raises(UserError, match=rf"{section}\.{field}"):
            make_agent(c, 4, 1)
            make_train_config(c)
    c = base_config()
    c.ibc.unknown = 1
    with pytest.raises(UserError, match=r"config.ibc has unknown field\(s\) \['unknown'\]"):
        make_agent(c, 4, 1)


def _run_dir(tmp_path, config, checkpoint=True):
    import os

    from ibc_jax.configs import write_operative_config

    write_operative_config(str(tmp_path), config)
    if checkpoint:
        os.makedirs(tmp_path / "checkpoints" / "10")
    return str(tmp_path)


def test_a_rerun_with_another_config_is_refused_naming_the_keys(tmp_path):
    import json

    from ibc_jax.configs import check_rerun, write_operative_config
    from ibc_jax.errors import UserError

    workdir = _run_dir(tmp_path, base_config())
    c = base_config()
    c.network.width, c.train.batch_size = 32, 64
    with pytest.raises(UserError, match=r"network.width: 256 -> 32.*train.batch_size: 512 -> 64.*"
                                        r"--tag or --add_time"):
        write_operative_config(workdir, c)
    assert json.load(open(tmp_path / "operative_config.json"))["network"]["width"] == 256
    c = base_config()
    c.train.num_steps = 5_000  # fewer steps than the run's: not a continuation
    with pytest.raises(UserError, match="train.num_steps: 10000 -> 5000"):
        check_rerun(workdir, c)
    c.train.num_steps = 20_000  # more steps: resume and train on
    write_operative_config(workdir, c)
    assert json.load(open(tmp_path / "operative_config.json"))["train"]["num_steps"] == 20_000
    check_rerun(workdir, c)


def test_a_run_directory_without_checkpoints_takes_a_new_config(tmp_path):
    from ibc_jax.configs import check_rerun

    workdir = _run_dir(tmp_path, base_config(), checkpoint=False)
    c = base_config()
    c.optimizer.learning_rate = 1e-4
    check_rerun(workdir, c)


def test_an_unreadable_operative_config_is_named(tmp_path):
    from ibc_jax.configs import check_rerun
    from ibc_jax.errors import UserError

    workdir = _run_dir(tmp_path, base_config())
    (tmp_path / "operative_config.json").write_text("{")
    with pytest.raises(UserError, match="operative_config.json: unreadable"):
        check_rerun(workdir, base_config())


def test_set_dotted_names_the_missing_part():
    import ml_collections

    from ibc_jax.configs import set_dotted
    from ibc_jax.errors import UserError

    c = ml_collections.ConfigDict({"a": {"b": 1}})
    set_dotted(c, "a.b", 2, "--set")
    assert c.a.b == 2
    with pytest.raises(UserError, match="--set 'x.b': the config has no section 'x'"):
        set_dotted(c, "x.b", 2, "--set")
    with pytest.raises(UserError, match="design override 'a.c': the config has no field 'c'"):
        set_dotted(c, "a.c", 2, "design override")


def test_records_carry_the_run_format_and_split_training_from_inference():
    """Every operative record carries the run format (older ones are refused, not
    reinterpreted); `training_sections` drops what only changes how a trained agent acts."""
    from ibc_jax.configs import (
        RUN_FORMAT,
        inference_sections,
        operative,
        training_sections,
    )

    c = base_config()
    record = operative(c)
    assert record["format"] == RUN_FORMAT and record["inference"]["average"] == 1
    c.inference.average = 4
    assert operative(c)["inference"]["average"] == 4
    assert make_agent(c, 3, 2).config.inference.average == 4
    train = training_sections(c)
    assert "inference" not in train and train["format"] == RUN_FORMAT
    assert not [k for k in train["langevin"] if k.startswith("again_")]
    assert train["langevin"]["num_iterations"] == c.langevin.num_iterations
    inf = inference_sections(c)
    assert inf["inference"]["average"] == 4 and set(inf["langevin"]) == {
        k for k in c.langevin if k.startswith("again_")}
    assert "train" not in inf and "network" not in inf


NAN = float("nan")


@pytest.mark.parametrize("key, value, message", [
    ("optimizer.learning_rate", NAN, r"optimizer.learning_rate must be a finite number > 0, "
                                     r"got nan"),
    ("optimizer.learning_rate", float("inf"), "optimizer.learning_rate must be a finite number"),
    ("ibc.temperature", NAN, "ibc.temperature must be a finite number > 0"),
    ("langevin.stepsize_init", NAN, "langevin.stepsize_init must be a finite number > 0"),
    ("langevin.noise_scale", NAN, "langevin.noise_scale must be a finite number >= 0"),
    ("dfo.temperature", NAN, "dfo.temperature must be a finite number > 0"),
    ("gradient_penalty.weight", NAN, "gradient_penalty.weight must be a finite number >= 0"),
    ("inference.coherence", NAN, "inference.coherence must be >= 0"),
    ("chains.near_expert_std", NAN, "chains.near_expert_std must be >= 0"),
    ("network.width", 10**9, r"network.width must be <= 65536, got 1000000000"),
    ("network.depth", 10**6, r"network.depth must be in \[1, 1024\]"),
    ("ibc.num_counter_examples", 10**7, r"ibc.num_counter_examples must be in \[1, 4096\]"),
    ("inference.num_action_samples", 10**8, r"inference.num_action_samples must be in "
                                            r"\[1, 65536\]"),
    ("langevin.num_iterations", 10**9, r"langevin.num_iterations must be in \[1, 1048576\]"),
    ("train.batch_size", 10**9, r"train.batch_size must be <= 1048576"),
])
def test_absurd_or_undefined_values_are_refused_naming_the_field(key, value, message):
    """Values that would diverge at once (NaN) or allocate beyond memory (XLA aborts the
    process: rc 134) are UserErrors naming the field, before anything runs."""
    from ibc_jax.configs import check_config, set_dotted
    from ibc_jax.errors import UserError

    c = base_config()
    set_dotted(c, key, value, "--config")
    with pytest.raises(UserError, match=message):
        check_config(c)
