"""Several trained agents of one config acting as one (acting only; each member is trained on
its own, with its own seed).

* `IBCEnsemble`: the energy is the mean of the members' energies, E(o, a) = (1/K) Σ_k E_k(o, a)
  — a product of experts. What the members agree on (a well at a face) stays; a well one
  member smears or misplaces is averaged with the others', so the draws land nearer the
  common modes and vary less from one training seed to the next.
* `MSEEnsemble`: the mean of the members' predictions (what averaging does to a regression).

An ensemble's state is `stack_states(states)`: the members' parameters (`params`,
`ema_params`, `batch_stats`) along a leading axis of size K, everything else — the
normaliser first — the first member's (members are trained on the same data, so their
normalisers agree to rounding).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ibc_jax.agents.common import AgentState
from ibc_jax.agents.ibc import IBCAgent
from ibc_jax.agents.mse import MSEAgent

STACKED = ("params", "ema_params", "batch_stats")


def stack_states(states) -> AgentState:
    """One `AgentState` of K ≥ 1 members (see the module docstring)."""
    states = list(states)
    if not states:
        raise ValueError("stack_states: no members")
    stacked = {name: jax.tree_util.tree_map(lambda *x: jnp.stack(x),
                                            *[getattr(s, name) for s in states])
               for name in STACKED}
    return states[0].replace(**stacked)


def num_members(state: AgentState) -> int:
    """K, the leading axis of a stacked state's parameters."""
    return int(jax.tree_util.tree_leaves(state.params)[0].shape[0])


def _member_parts(state: AgentState) -> dict:
    return {name: getattr(state, name) for name in STACKED}


@dataclasses.dataclass(frozen=True)
class IBCEnsemble(IBCAgent):
    """`IBCAgent`'s inference over the mean energy of a stacked state's members."""

    def energy_fn(self, variables):
        member_fn = lambda v, obs, actions: IBCAgent.energy_fn(self, v)(obs, actions)
        return lambda obs, actions: jnp.mean(
            jax.vmap(member_fn, in_axes=(0, None, None))(variables, obs, actions), axis=0)


@dataclasses.dataclass(frozen=True)
class MSEEnsemble(MSEAgent):
    """`MSEAgent.act` averaged over a stacked state's members."""

    def act(self, state: AgentState, obs: jnp.ndarray, key: jax.Array | None = None):
        one = lambda parts: MSEAgent.act(self, state.replace(**parts), obs)
        return jnp.mean(jax.vmap(one)(_member_parts(state)), axis=0)


def ensemble_of(agent):
    """The ensemble agent of `agent`'s kind and config (`IBCEnsemble` / `MSEEnsemble`)."""
    kinds = {IBCAgent: IBCEnsemble, MSEAgent: MSEEnsemble}
    for base, kind in kinds.items():
        if isinstance(agent, base):
            return kind(agent.config, agent.obs_dim, agent.act_dim)
    raise TypeError(f"ensemble_of: no ensemble for {type(agent).__name__}")
