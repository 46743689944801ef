"""Agents: implicit (energy-based) BC and explicit (MSE) BC, sharing one functional interface."""

from ibc_jax.agents.common import AgentState, NetworkConfig, OptimizerConfig
from ibc_jax.agents.ibc import IBCAgent, IBCConfig, InferenceConfig
from ibc_jax.agents.mse import MSEAgent, MSEConfig

__all__ = [
    "AgentState",
    "IBCAgent",
    "IBCConfig",
    "InferenceConfig",
    "MSEAgent",
    "MSEConfig",
    "NetworkConfig",
    "OptimizerConfig",
]
