"""Selectors of the live facilitator made of trained models: where the next fixation lands
(`agent_selector`: an IBC or MSE agent on `live.LIVE_LAYOUT` features), and when a shift
starts (`hazard_selector`: a *when* model drawn every tick, the *where* agent asked only when
it fires, its gain steered on line by `live.RateControl`). `learned_selector` builds either
from a config, as one function of the trained states (one compilation serves them all).

A selector is `live.Selector`: `init(key, features) -> carry`, `propose(carry, features,
key) -> (target, carry)`, pure and jittable; targets are (yaw, pitch) in rad.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ibc_jax.tasks.gaze.live import (
    LIVE_LAYOUT,
    WHERE_FRAMES,
    LiveConfig,
    P,
    RateControl,
    Selector,
    head_frame,
)


def agent_selector(agent, agent_state, face_candidates: bool = False,
                   where_frame: str = "world") -> Selector:
    """A trained `IBCAgent` / `MSEAgent` (on `LIVE_LAYOUT` features, 2-D targets) as a
    selector. An IBC agent carries its previous target, so with `inference.warm_start` or
    `inference.coherence` each proposal starts from (or prefers) it; MSE carries nothing.
    `face_candidates`: an IBC agent also scores the present participants' faces.
    `where_frame = "head"`: the agent was trained by `where_pairs` in the head's frame; its
    proposals are turned back into the robot's (gaze + shift)."""
    if where_frame not in WHERE_FRAMES:
        raise ValueError(f"live: where_frame must be one of {WHERE_FRAMES}, got {where_frame!r}")
    head = where_frame == "head"
    inference = getattr(agent.config, "inference", None)
    stateful = inference is not None and (inference.warm_start is not None
                                          or inference.coherence > 0)
    if face_candidates and stateful:
        raise ValueError("live: face_candidates are scored by cold inference only; drop "
                         "inference.warm_start and inference.coherence, or face_candidates")

    def act(feat, key, **kwargs):
        gaze = LIVE_LAYOUT.get(feat, "gaze")
        seen = head_frame(feat) if head else feat
        if face_candidates and inference is not None:
            kwargs.update(candidates=LIVE_LAYOUT.get(seen, "faces").reshape(P, 2),
                          candidates_valid=LIVE_LAYOUT.get(feat, "present") > 0)
        if head and "previous" in kwargs:
            kwargs["previous"] = kwargs["previous"].at[:2].add(-gaze)
        out = agent.act(agent_state, seen, key, **kwargs)
        return out.at[:2].add(gaze) if head else out

    if not stateful:
        return Selector(init=lambda key, feat: jnp.zeros(2, jnp.float32),
                        propose=lambda c, feat, key: (act(feat, key), c))

    def propose(previous, feat, key):
        target = act(feat, key, previous=previous)
        return target, target

    return Selector(init=lambda key, feat: act(feat, key), propose=propose)


GAIN_RANGE = (0.25, 4.0)


def hazard_selector(where: Selector, when_agent, when_state, gain: float = 1.0,
                    rate: RateControl | None = None) -> Selector:
    """*When* and *where* apart (`LiveConfig.target = "hazard"`): on every tick the *when*
    model (an agent regressing `shift_starts`: the per-tick probability that a shift starts,
    times the gain, clipped to [0, 1]) is drawn; when it fires, `where` proposes the landing
    point of the next fixation (only then: the *where* model runs on a firing tick alone).
    The gain starts at `gain`; with `rate` it is steered on line (`RateControl`). Proposes
    `[yaw, pitch, fire]`; carries `(where's carry, log gain)`."""
    lo, hi = np.log(GAIN_RANGE[0]), np.log(GAIN_RANGE[1])

    def init(key, feat):
        return where.init(key, feat), jnp.float32(np.log(gain))

    def propose(carry, feat, key):
        where_carry, log_gain = carry
        k_when, k_where = jax.random.split(key)
        p = jnp.clip(jnp.exp(log_gain) * when_agent.act(when_state, feat)[0], 0.0, 1.0)
        fire = jax.random.uniform(k_when) < p
        gaze = LIVE_LAYOUT.get(feat, "gaze")
        target, where_carry = jax.lax.cond(
            fire, lambda: where.propose(where_carry, feat, k_where),
            lambda: (gaze, where_carry))
        if rate is not None:
            launched = fire & (jnp.linalg.norm(target - gaze) > rate.launch_rad)
            step = (rate.rate - launched.astype(jnp.float32)) / (rate.rate * rate.tau_ticks)
            log_gain = jnp.clip(log_gain + step, lo, hi)
        return (jnp.concatenate([target, fire.astype(jnp.float32)[None]]),
                (where_carry, log_gain))

    return Selector(init=init, propose=propose)


def learned_selector(agent, when_agent=None, cfg: LiveConfig | None = None
                     ) -> Callable[[Any], Selector]:
    """`states -> Selector` of a trained agent: `agent_selector(agent, states)`, or with a
    *when* agent (`target = "hazard"`), `hazard_selector` of `states = {"where": …, "when":
    …}` with `cfg`'s gain and rate control — one function of a pytree, so one compilation
    serves every trained state."""
    cfg = LiveConfig() if cfg is None else cfg
    if when_agent is None:
        return lambda states: agent_selector(agent, states, cfg.face_candidates,
                                             cfg.where_frame)
    return lambda states: hazard_selector(agent_selector(agent, states["where"],
                                                         cfg.face_candidates, cfg.where_frame),
                                          when_agent, states["when"], cfg.hazard_gain,
                                          cfg.rate_control)
