"""Experiment configuration: one `ml_collections.ConfigDict` per run, turned into agents here.

Experiment config files (`experiments/configs/*.py`, each with `get_config()`) start from
`base_config()`, which holds the original IBC defaults, and override what differs. Scripts take
them with `config_flags.DEFINE_config_file("config", ...)`, so any field can be overridden on the
command line (`--config.network.width=2048`), in place of the original's gin bindings.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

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
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json
from ibc_jax.losses import GradientPenaltyConfig
from ibc_jax.samplers import DFOConfig, LangevinConfig
from ibc_jax.training import TrainConfig, has_checkpoint

AGENTS = ("ibc", "mse")
IBC_FIELDS = ("num_counter_examples", "fraction_langevin", "fraction_dfo", "temperature")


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


def _check_fields(section, known, name: str) -> None:
    unknown = sorted(set(dict(section)) - set(known))
    if unknown:
        raise UserError(f"config.{name} has unknown field(s) {unknown}; known: {sorted(known)}")


def _build(cls, section, name: str):
    _check_fields(section, [f.name for f in dataclasses.fields(cls)], name)
    return cls(**dict(section))


def make_agent(config: ml_collections.ConfigDict, obs_dim: int, act_dim: int):
    """`IBCAgent` or `MSEAgent` for `config.agent`, with every section validated."""
    if config.agent not in AGENTS:
        raise UserError(f"config.agent must be one of {AGENTS}, got {config.agent!r}")
    network = _build(NetworkConfig, config.network, "network")
    optimizer = _build(OptimizerConfig, config.optimizer, "optimizer")
    if config.agent == "mse":
        return MSEAgent(MSEConfig(network=network, optimizer=optimizer), obs_dim, act_dim)
    langevin = _build(LangevinConfig, config.langevin, "langevin")
    gp = dict(config.gradient_penalty)
    gp_cfg = _build(GradientPenaltyConfig, gp, "gradient_penalty") if gp.pop("enabled") else None
    inf = config.inference
    _check_fields(inf, ("num_action_samples", "sampler", "langevin_num_iterations",
                        "optimize_again", "warm_start"), "inference")
    _check_fields(config.ibc, IBC_FIELDS, "ibc")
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


def check_config(config: ml_collections.ConfigDict) -> None:
    """Builds the agent (dimensions 1) and the schedule once: a `UserError` names a bad field."""
    make_agent(config, 1, 1)
    make_train_config(config)


# Keys a rerun of a run directory may change: a larger `train.num_steps` continues the run.
EXTENDABLE = ("train.num_steps",)


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict) and tree:
        out = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def config_changes(old: dict, new: dict) -> dict[str, tuple]:
    """`{dotted key: (old value, new value)}` for every leaf that differs (absent: `None`)."""
    a, b = _flatten(old), _flatten(new)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def check_rerun(workdir: str, config: ml_collections.ConfigDict,
                hint: str = "use a new --tag or --add_time") -> None:
    """Refuses (`UserError`) to run `config` in a `workdir` whose `operative_config.json`
    records another configuration, once the directory holds a checkpoint.

    A run directory belongs to one configuration: its checkpoints and metrics were made by it.
    The only change accepted is a larger `train.num_steps` (resume and train further). The
    message lists the keys that differ (`old -> new`) and ends with `hint`. A directory without
    checkpoints (a run that stopped before its first one) holds no state and may be reused.
    """
    path = os.path.join(workdir, "operative_config.json")
    if not os.path.exists(path) or not has_checkpoint(workdir):
        return
    try:
        with open(path) as f:
            old = json.load(f)
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: unreadable ({e}); delete {workdir} or {hint}") from e
    changes = config_changes(old, json.loads(config.to_json()))
    steps = changes.pop("train.num_steps", None)
    if steps is not None and not (isinstance(steps[0], int) and isinstance(steps[1], int)
                                  and steps[1] > steps[0]):
        changes["train.num_steps"] = steps  # fewer steps than already trained: not a resume
    if changes:
        listed = ", ".join(f"{k}: {o!r} -> {n!r}" for k, (o, n) in changes.items())
        raise UserError(f"{workdir} holds a run of another configuration ({path}: {listed}); "
                        f"its checkpoints do not belong to this one: {hint}")


def write_operative_config(workdir: str, config: ml_collections.ConfigDict,
                           hint: str = "use a new --tag or --add_time") -> None:
    """`workdir/operative_config.json` (sorted keys), written atomically after `check_rerun`."""
    check_rerun(workdir, config, hint)
    atomic_json(os.path.join(workdir, "operative_config.json"), json.loads(config.to_json()),
                sort_keys=True)
