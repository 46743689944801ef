"""Experiment configuration: one `ml_collections.ConfigDict` per run, turned into agents here.

Experiment config files (`experiments/configs/*.py`, each with `get_config()`) start from
`base_config()`, which holds the original IBC defaults, and override what differs. Scripts take
them with `config_flags.DEFINE_config_file("config", ...)`, so any field can be overridden on the
command line (`--config.network.width=2048`), in place of the original's gin bindings.
"""

from __future__ import annotations

import dataclasses

import ml_collections

from ibc_jax.agents import (
    ChainConfig,
    IBCAgent,
    IBCConfig,
    InferenceConfig,
    MSEAgent,
    MSEConfig,
    WarmStartConfig,
)
from ibc_jax.agents.common import NetworkConfig, OptimizerConfig
from ibc_jax.losses import GradientPenaltyConfig
from ibc_jax.samplers import DFOConfig, LangevinConfig
from ibc_jax.training import TrainConfig

AGENTS = ("ibc", "mse")


def _defaults(cls) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls)}


def base_config() -> ml_collections.ConfigDict:
    """The original particle configuration (IBC Langevin 256 × 2) with every knob exposed."""
    c = ml_collections.ConfigDict()
    c.agent = "ibc"
    c.network = _defaults(NetworkConfig)
    c.optimizer = _defaults(OptimizerConfig)
    c.train = _defaults(TrainConfig)
    c.ibc = ml_collections.ConfigDict(
        dict(num_counter_examples=8, fraction_langevin=1.0, fraction_dfo=0.0, temperature=1.0)
    )
    c.gradient_penalty = dict(enabled=True, **_defaults(GradientPenaltyConfig))
    c.langevin = ml_collections.ConfigDict(_defaults(LangevinConfig))
    c.dfo = _defaults(DFOConfig)
    # Inference: None means "same as training" for the Langevin iterations.
    c.inference = ml_collections.ConfigDict(
        dict(num_action_samples=512, sampler="langevin", langevin_num_iterations=0,
             optimize_again=False,
             warm_start=dict(enabled=False, **_defaults(WarmStartConfig)))
    )
    c.chains = _defaults(ChainConfig)
    return c


def _build(cls, section, name: str):
    known = {f.name for f in dataclasses.fields(cls)}
    values = dict(section)
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"config.{name} has unknown field(s) {unknown}; known: {sorted(known)}")
    return cls(**values)


def make_agent(config: ml_collections.ConfigDict, obs_dim: int, act_dim: int):
    """`IBCAgent` or `MSEAgent` for `config.agent`, with every section validated."""
    if config.agent not in AGENTS:
        raise ValueError(f"config.agent must be one of {AGENTS}, got {config.agent!r}")
    network = _build(NetworkConfig, config.network, "network")
    optimizer = _build(OptimizerConfig, config.optimizer, "optimizer")
    if config.agent == "mse":
        return MSEAgent(MSEConfig(network=network, optimizer=optimizer), obs_dim, act_dim)
    langevin = _build(LangevinConfig, config.langevin, "langevin")
    gp = dict(config.gradient_penalty)
    gp_cfg = _build(GradientPenaltyConfig, gp, "gradient_penalty") if gp.pop("enabled") else None
    inf = config.inference
    warm = dict(inf.warm_start) if "warm_start" in inf else {"enabled": False}
    warm_cfg = _build(WarmStartConfig, warm, "inference.warm_start") if warm.pop("enabled") else None
    chains = _build(ChainConfig, config.chains, "chains") if "chains" in config else ChainConfig()
    inference_langevin = dataclasses.replace(
        langevin,
        num_iterations=inf.langevin_num_iterations or langevin.num_iterations,
        optimize_again=inf.optimize_again,
    )
    ibc = IBCConfig(
        network=network,
        optimizer=optimizer,
        langevin=dataclasses.replace(langevin, optimize_again=False),
        dfo=_build(DFOConfig, config.dfo, "dfo"),
        gradient_penalty=gp_cfg,
        inference=InferenceConfig(
            num_action_samples=inf.num_action_samples, sampler=inf.sampler,
            langevin=inference_langevin, warm_start=warm_cfg,
        ),
        chains=chains,
        **dict(config.ibc),
    )
    return IBCAgent(ibc, obs_dim, act_dim)


def make_train_config(config: ml_collections.ConfigDict) -> TrainConfig:
    return _build(TrainConfig, config.train, "train")
