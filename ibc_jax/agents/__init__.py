"""Agents: implicit (energy-based) BC and explicit (MSE) BC, sharing one functional interface."""

from ibc_jax.agents.common import AgentState, OptimizerConfig
from ibc_jax.agents.ibc import (
    ChainConfig,
    IBCAgent,
    IBCConfig,
    InferenceConfig,
    WarmStartConfig,
)
from ibc_jax.agents.mse import MSEAgent, MSEConfig
from ibc_jax.networks import NetworkConfig

__all__ = [
    "AgentState",
    "ChainConfig",
    "IBCAgent",
    "IBCConfig",
    "InferenceConfig",
    "MSEAgent",
    "MSEConfig",
    "NetworkConfig",
    "OptimizerConfig",
    "WarmStartConfig",
]
