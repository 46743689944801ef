"""Experiment configuration: one `ml_collections.ConfigDict` per run, turned into agents here.

The agent config dataclasses (`IBCConfig`, `MSEConfig`, their nested configs, `TrainConfig`) are
the one source of every default: `base_config(agent)` writes their values out as ConfigDict
sections and `make_agent` builds the dataclasses back from them (validating each field).
Experiment config files (`experiments/configs/*.py`, each with `get_config()`) start from
`base_config()`, the original IBC defaults, and override what differs. Scripts take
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
from ibc_jax.agents.common import OptimizerConfig
from ibc_jax.checkpoints import has_checkpoint
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json
from ibc_jax.losses import GradientPenaltyConfig
from ibc_jax.networks import NetworkConfig
from ibc_jax.samplers import DFOConfig, LangevinConfig
from ibc_jax.training import TrainConfig

AGENTS = ("ibc", "mse")
# The sections each agent reads; a config's other agent sections are inert (`operative`).
AGENT_SECTIONS = {
    "mse": ("network", "optimizer", "train"),
    "ibc": ("network", "optimizer", "train", "ibc", "gradient_penalty", "langevin", "dfo",
            "inference", "chains"),
}
DEFAULT_AGENTS = {"ibc": IBCConfig(), "mse": MSEConfig()}


def _fields(obj, exclude=()) -> dict:
    """The fields of config dataclass `obj` that are not themselves configs (annotated
    `...Config` or `...Config | None`), but `exclude`."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)
            if f.name not in exclude and "Config" not in str(f.type)}


def base_config(agent: str = "ibc") -> ml_collections.ConfigDict:
    """`agent`'s sections with every knob exposed, each default read from the agent's config
    dataclasses (`IBCConfig()`: the original particle IBC Langevin 256 × 2; `MSEConfig()`:
    the original MSE 256 × 2, dropout 0.1) and `TrainConfig()`; `make_agent` builds them back.

    IBC sections: `ibc` (IBCConfig's scalars), `gradient_penalty` (+ `enabled`), `langevin`
    (the training chains; `optimize_again` is an inference option, under `inference`), `dfo`,
    `inference` (`langevin_num_iterations`: 0 = as `langevin.num_iterations`; `warm_start`
    + `enabled`; `coherence`; `average`, `average_temperature`; `sample_temperature`), `chains`.
    """
    if agent not in AGENTS:
        raise UserError(f"config.agent must be one of {AGENTS}, got {agent!r}")
    default = DEFAULT_AGENTS[agent]
    c = ml_collections.ConfigDict()
    c.agent = agent
    c.network = dataclasses.asdict(default.network)
    c.optimizer = dataclasses.asdict(default.optimizer)
    c.train = dataclasses.asdict(TrainConfig())
    if agent == "mse":
        return c
    c.ibc = _fields(default)
    gp = default.gradient_penalty
    c.gradient_penalty = dict(enabled=gp is not None,
                              **dataclasses.asdict(gp or GradientPenaltyConfig()))
    c.langevin = _fields(default.langevin, exclude=("optimize_again",))
    c.dfo = dataclasses.asdict(default.dfo)
    inf = default.inference
    warm = inf.warm_start
    c.inference = ml_collections.ConfigDict(dict(
        **_fields(inf), langevin_num_iterations=0,
        optimize_again=(inf.langevin or default.langevin).optimize_again,
        warm_start=dict(enabled=warm is not None,
                        **dataclasses.asdict(warm or WarmStartConfig()))))
    c.chains = dataclasses.asdict(default.chains)
    return c


def set_dotted(config: ml_collections.ConfigDict, key: str, value, source: str) -> None:
    """`config[a][b][c] = value` for `key = "a.b.c"`, in place; every part must exist already
    (`UserError` naming `source`, the key and the missing part)."""
    *path, leaf = key.split(".")
    node = config
    for part in path:
        if part not in node:
            raise UserError(f"{source} {key!r}: the config has no section {part!r}")
        node = node[part]
    if leaf not in node:
        raise UserError(f"{source} {key!r}: the config has no field {leaf!r}")
    node[leaf] = value


def _check_fields(section, known, name: str) -> None:
    unknown = sorted(set(dict(section)) - set(known))
    if unknown:
        raise UserError(f"config.{name} has unknown field(s) {unknown}; known: {sorted(known)}")


def _build(cls, section, name: str):
    _check_fields(section, [f.name for f in dataclasses.fields(cls)], name)
    return cls(**dict(section))


def _section(config, name: str) -> dict:
    if name not in config:
        raise UserError(f"config has no section {name!r}, which a {config.agent} agent needs "
                        f"(start the config from ibc_jax.configs.base_config({config.agent!r}))")
    return dict(config[name])


def make_agent(config: ml_collections.ConfigDict, obs_dim: int, act_dim: int):
    """`IBCAgent` or `MSEAgent` for `config.agent`, with every section it reads validated."""
    if config.agent not in AGENTS:
        raise UserError(f"config.agent must be one of {AGENTS}, got {config.agent!r}")
    network = _build(NetworkConfig, _section(config, "network"), "network")
    optimizer = _build(OptimizerConfig, _section(config, "optimizer"), "optimizer")
    if config.agent == "mse":
        return MSEAgent(MSEConfig(network=network, optimizer=optimizer), obs_dim, act_dim)
    langevin_fields = _section(config, "langevin")
    _check_fields(langevin_fields, [f.name for f in dataclasses.fields(LangevinConfig)
                                    if f.name != "optimize_again"], "langevin")
    langevin = LangevinConfig(**langevin_fields)
    gp = _section(config, "gradient_penalty")
    gp_cfg = _build(GradientPenaltyConfig, gp, "gradient_penalty") if gp.pop("enabled") else None
    inf = _section(config, "inference")
    _check_fields(inf, ("num_action_samples", "sampler", "langevin_num_iterations",
                        "optimize_again", "warm_start", "coherence", "average",
                        "average_temperature", "sample_temperature", "refine_iterations"),
                 "inference")
    ibc_fields = _section(config, "ibc")
    _check_fields(ibc_fields, _fields(IBCConfig()), "ibc")
    warm = dict(inf["warm_start"])
    warm_cfg = _build(WarmStartConfig, warm, "inference.warm_start") if warm.pop("enabled") else None
    inference_langevin = dataclasses.replace(
        langevin,
        num_iterations=inf["langevin_num_iterations"] or langevin.num_iterations,
        optimize_again=inf["optimize_again"],
    )
    ibc = IBCConfig(
        network=network,
        optimizer=optimizer,
        langevin=langevin,
        dfo=_build(DFOConfig, _section(config, "dfo"), "dfo"),
        gradient_penalty=gp_cfg,
        inference=InferenceConfig(
            num_action_samples=inf["num_action_samples"], sampler=inf["sampler"],
            langevin=inference_langevin, warm_start=warm_cfg,
            coherence=inf["coherence"], average=inf["average"],
            average_temperature=inf["average_temperature"],
            sample_temperature=inf["sample_temperature"],
            refine_iterations=inf.get("refine_iterations", 0),  # older exports: none
        ),
        chains=_build(ChainConfig, _section(config, "chains"), "chains"),
        **ibc_fields,
    )
    return IBCAgent(ibc, obs_dim, act_dim)


# The format of run records (`operative`): a run directory recorded by another format is
# refused (`check_rerun`), never reinterpreted.
RUN_FORMAT = 2


def operative(config: ml_collections.ConfigDict | dict) -> dict:
    """`config` as JSON data without the agent sections its agent does not read (an MSE
    config's IBC sections), with the run format: what a run directory records."""
    out = json.loads(config.to_json()) if isinstance(config, ml_collections.ConfigDict) else (
        json.loads(json.dumps(dict(config), default=str)))
    used = AGENT_SECTIONS.get(out.get("agent"), ())
    for name in set(AGENT_SECTIONS["ibc"]) - set(used):
        out.pop(name, None)
    out.setdefault("format", RUN_FORMAT)
    return out


def _is_inference_key(section: str, key: str) -> bool:
    """Keys that only change how a trained agent acts: the inference section, and the Langevin
    section's second ('again') pass, which runs at inference."""
    return section == "inference" or (section == "langevin" and key.startswith("again_"))


def training_sections(config) -> dict:
    """`operative(config)` without the inference keys: what shapes the checkpoints."""
    out = operative(config)
    for section in list(out):
        if isinstance(out[section], dict):
            out[section] = {k: v for k, v in out[section].items()
                            if not _is_inference_key(section, k)}
            if not out[section]:
                out.pop(section)
    return out


def inference_sections(config) -> dict:
    """The inference keys of `operative(config)` (`{section: {key: value}}`)."""
    out = {}
    for section, values in operative(config).items():
        if isinstance(values, dict):
            keys = {k: v for k, v in values.items() if _is_inference_key(section, k)}
            if keys:
                out[section] = keys
    return out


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


def check_rerun(workdir: str, config: ml_collections.ConfigDict | dict,
                hint: str = "use a new --tag or --add_time") -> None:
    """Refuses (`UserError`) to run `config` in a `workdir` whose `operative_config.json`
    records another configuration, once the directory holds a checkpoint. Both sides are
    compared as `operative` records (sections the agent does not read do not count).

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
    if not isinstance(old, dict) or old.get("format") != RUN_FORMAT:
        found = old.get("format", "none (older code)") if isinstance(old, dict) else "?"
        raise UserError(f"{workdir} holds a run of record format {found}, this code writes "
                        f"format {RUN_FORMAT}: its checkpoints are not read as another format; "
                        f"{hint}")
    changes = config_changes(operative(old), operative(config))
    steps = changes.pop("train.num_steps", None)
    if steps is not None and not (isinstance(steps[0], int) and isinstance(steps[1], int)
                                  and steps[1] > steps[0]):
        changes["train.num_steps"] = steps  # fewer steps than already trained: not a resume
    if changes:
        listed = ", ".join(f"{k}: {o!r} -> {n!r}" for k, (o, n) in changes.items())
        raise UserError(f"{workdir} holds a run of another configuration ({path}: {listed}); "
                        f"its checkpoints do not belong to this one: {hint}")


def write_operative_config(workdir: str, config: ml_collections.ConfigDict | dict,
                           hint: str = "use a new --tag or --add_time") -> None:
    """`workdir/operative_config.json`: the `operative` record of `config` (sorted keys),
    written atomically after `check_rerun`."""
    check_rerun(workdir, config, hint)
    atomic_json(os.path.join(workdir, "operative_config.json"), operative(config),
                sort_keys=True)
