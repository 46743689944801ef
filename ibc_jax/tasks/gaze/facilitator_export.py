"""The live facilitator's export directory: what acting needs, written once after training and
loaded by `facilitator.Facilitator.load`.

* `facilitator.json` (`META`): the format version (`EXPORT_FORMAT`; formats `READS_FORMATS` are
  read), the agent's config and dimensions, the `live.LiveConfig` (frame rate, executor, fitted
  shift timing), the input layout, the facilitator label, the training sessions and record, and
  for a `"hazard"` target the *when* model's config;
* `state.msgpack` (`STATE`): the *where* agent's state (for an ensemble of `members` trained
  agents, `agents.ensemble`, their states stacked along a leading axis);
* `when.msgpack` (`WHEN_STATE`): the *when* model's state.

Every file is written atomically. A missing, unreadable or foreign export, another format or
input layout, or a state that does not fit its config raises `FacilitatorError` naming the file
and the field.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np
from flax import serialization

from ibc_jax.agents.ensemble import ensemble_of, num_members, stack_states
from ibc_jax.errors import UserError
from ibc_jax.io import atomic_json, atomic_write
from ibc_jax.normalizers import fit_normalization
from ibc_jax.tasks.gaze import live
from ibc_jax.tasks.gaze.primitives import ShiftTiming

EXPORT_FORMAT = 3
READS_FORMATS = (1, 2, 3)  # 1: no *when* model (targets other than "hazard"); 3: `members`
META = "facilitator.json"
STATE = "state.msgpack"
WHEN_STATE = "when.msgpack"


class FacilitatorError(UserError):
    """A bad export directory or a bad call (names the file, field or value)."""


def export(path: str, agent_config: dict, agent_state, cfg: live.LiveConfig,
           label: str = "", trained_on=(), record: dict | None = None,
           when: tuple | None = None, members: int = 1) -> str:
    """Writes the export directory `path` (atomically, file by file): `facilitator.json`
    (format, agent config, dimensions, live config, layout, label, training sessions, the
    training record, the *when* model's config) and `state.msgpack` (+ `when.msgpack`);
    returns `path`. `when`: `(agent config, state)` of the *when* model, required for
    `cfg.target = "hazard"` and refused otherwise. `members` > 1: `agent_state` stacks that
    many trained agents (`agents.ensemble.stack_states`), loaded back as their ensemble."""
    if (when is None) != (cfg.target != "hazard"):
        raise FacilitatorError(f"{path}: target {cfg.target!r} "
                               + ("needs a *when* model" if when is None else
                                  "takes no *when* model"))
    if members < 1 or (members > 1 and num_members(agent_state) != members):
        raise FacilitatorError(f"{path}: members {members}, but the state stacks "
                               f"{num_members(agent_state) if members > 1 else 1}")
    meta = {
        "format": EXPORT_FORMAT, "agent": agent_config["agent"], "agent_config": agent_config,
        "obs_dim": live.LIVE_LAYOUT.dim, "act_dim": cfg.act_dim, "members": members,
        "live": {**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                    if f.name != "timing"}, "timing": dataclasses.asdict(cfg.timing)},
        "layout": [list(f) for f in live.LIVE_LAYOUT.fields], "label": label,
        "trained_on": list(trained_on), "record": record or {},
        "when": None if when is None else {"agent_config": when[0], "act_dim": 1},
    }
    os.makedirs(path, exist_ok=True)
    files = [(STATE, agent_state)] + ([] if when is None else [(WHEN_STATE, when[1])])
    for name, state in files:
        data = serialization.to_bytes(state)
        atomic_write(os.path.join(path, name), lambda f, data=data: f.write(data), binary=True)
    atomic_json(os.path.join(path, META), meta, sort_keys=True)
    return path


def _restore(agent, state_path: str, members: int = 1):
    """The agent's state from `state_path` (msgpack), into a template of its structure
    (`members` > 1: a stacked ensemble state)."""
    zeros_obs = np.zeros((2, agent.obs_dim), np.float32)
    zeros_act = np.stack([-np.ones(agent.act_dim), np.ones(agent.act_dim)]).astype(np.float32)
    template = agent.init(jax.random.key(0),
                          fit_normalization(zeros_obs, zeros_act, -1.0, 1.0, agent.action_norm))
    if members > 1:
        template = stack_states([template] * members)
    try:
        with open(state_path, "rb") as f:
            return serialization.from_bytes(template, f.read())
    except (OSError, ValueError, KeyError) as e:
        raise FacilitatorError(f"{state_path}: cannot restore the agent's state "
                               f"({type(e).__name__}: {e})") from None


def load_export(path: str):
    """`(meta, agent, agent_state, live_config, when)` of an export directory; `when`:
    `(agent, state)` of the *when* model, or None."""
    import ml_collections

    from ibc_jax import configs  # the agent factory (ml_collections configs)

    meta_path = os.path.join(path, META)
    try:
        with open(meta_path, encoding="utf-8") as f:
            meta = json.load(f)
    except FileNotFoundError:
        raise FacilitatorError(f"{path}: not a facilitator export ({META} missing)") from None
    except (OSError, ValueError) as e:
        raise FacilitatorError(f"{meta_path}: unreadable ({e})") from None
    found = meta.get("format") if isinstance(meta, dict) else "?"
    if found not in READS_FORMATS:
        raise FacilitatorError(f"{meta_path}: export format {found}, this code reads formats "
                               f"{', '.join(map(str, READS_FORMATS))}; export it again")
    layout = [tuple(f) for f in meta.get("layout", [])]
    if layout != [tuple(f) for f in live.LIVE_LAYOUT.fields]:
        raise FacilitatorError(f"{meta_path}: field 'layout' {layout} is not this code's input "
                               f"layout {list(live.LIVE_LAYOUT.fields)}; export it again")
    try:
        cfg_fields = dict(meta["live"])
        timing = ShiftTiming(**cfg_fields.pop("timing"))
        cfg = live.LiveConfig(**cfg_fields, timing=timing)
        if int(meta["act_dim"]) != cfg.act_dim:
            raise ValueError(f"act_dim {meta['act_dim']} does not fit target {cfg.target!r}")
        agent = configs.make_agent(ml_collections.ConfigDict(meta["agent_config"]),
                                   int(meta["obs_dim"]), int(meta["act_dim"]))
        members = int(meta.get("members", 1))
        if members < 1:
            raise ValueError(f"members {members} (must be >= 1)")
        if members > 1:
            agent = ensemble_of(agent)
        when_meta = meta.get("when")
        if (when_meta is None) != (cfg.target != "hazard"):
            raise ValueError(f"field 'when' is {when_meta!r}, target {cfg.target!r}")
        when_agent = None if when_meta is None else configs.make_agent(
            ml_collections.ConfigDict(when_meta["agent_config"]), int(meta["obs_dim"]),
            int(when_meta["act_dim"]))
    except (KeyError, TypeError, ValueError) as e:
        raise FacilitatorError(f"{meta_path}: bad field ({type(e).__name__}: {e})") from None
    state = _restore(agent, os.path.join(path, STATE), members)
    when = None if when_agent is None else (
        when_agent, _restore(when_agent, os.path.join(path, WHEN_STATE)))
    return meta, agent, state, cfg, when
