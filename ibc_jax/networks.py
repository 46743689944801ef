"""Networks of the original IBC: dense trunks (pre-activation ResNet or plain MLP + dropout), the
energy MLP and the MSE MLP.

`layers` picks the trunk as the original's `MLPEBM.layers` does: "resnet" = 'ResNetPreActivation'
(the Langevin configs), "mlp" = 'MLPDropout' (the particle DFO config).

Every module takes one `NetworkConfig` (the only place the trunk's settings are declared and
validated). All modules are `flax.linen` modules, i.e. pure functions of (params, inputs) once `apply`-ed.
Shapes: observations are flat vectors `[..., obs_dim]` (history already stacked), actions
`[..., act_dim]`; both already normalised by `ibc_jax.normalizers`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Literal

import flax.linen as nn
import jax.numpy as jnp

from ibc_jax.errors import UserError

Norm = Literal["none", "layer", "batch"]
NORMS = ("none", "layer", "batch")
KERNEL_INITS = ("normal", "lecun")
LAYERS = ("resnet", "mlp")
# Size bounds: a trunk past them would not fit a machine's memory (XLA aborts the process
# instead of raising); far above any useful setting (the original's largest: 2048 x 8).
MAX_WIDTH = 1 << 16
MAX_PARAM_BYTES = 1 << 30  # float32 parameters; Adam keeps three more copies while training


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """The dense trunk, declared and validated here only: `layers` "resnet" (pre-activation
    ResNet, `depth` even, `norm` none/layer/batch) or "mlp" (`depth` × Dense + relu + dropout,
    no norm), `width` units, `dropout_rate` in [0, 1), `kernel_init` "normal" (the original's
    normal(0.05)) or "lecun". A bad field raises `UserError` naming it."""

    width: int = 256
    depth: int = 2
    dropout_rate: float = 0.0
    norm: Norm = "none"
    kernel_init: str = "normal"
    layers: str = "resnet"

    def __post_init__(self):
        if self.layers not in LAYERS:
            raise UserError(f"network.layers must be one of {LAYERS}, got {self.layers!r}")
        if self.width <= 0:
            raise UserError(f"network.width must be positive, got {self.width}")
        if self.width > MAX_WIDTH:
            raise UserError(f"network.width must be <= {MAX_WIDTH}, got {self.width}")
        if not 1 <= self.depth <= 1024:
            raise UserError(f"network.depth must be in [1, 1024], got {self.depth}")
        if self.layers == "resnet" and (self.depth < 2 or self.depth % 2):
            raise UserError("network.depth must be an even number >= 2 (blocks of two layers), "
                            f"got {self.depth}")
        if self.layers == "mlp" and self.depth < 1:
            raise UserError(f"network.depth must be >= 1, got {self.depth}")
        if self.layers == "mlp" and self.norm != "none":
            raise UserError("network.norm must be 'none' with layers='mlp' (as the original), "
                            f"got {self.norm!r}")
        if not 0.0 <= self.dropout_rate < 1.0:
            raise UserError(f"network.dropout_rate must be in [0, 1), got {self.dropout_rate}")
        if self.norm not in NORMS:
            raise UserError(f"network.norm must be one of {NORMS}, got {self.norm!r}")
        if self.kernel_init not in KERNEL_INITS:
            raise UserError(f"network.kernel_init must be one of {KERNEL_INITS}, got "
                            f"{self.kernel_init!r}")
        size = 4 * self.min_parameters()
        if size > MAX_PARAM_BYTES:
            raise UserError(
                f"network.width = {self.width} with network.depth = {self.depth} needs at least "
                f"{self.min_parameters():,} parameters ({size / 2**30:.1f} GiB as float32), "
                f"more than the {MAX_PARAM_BYTES / 2**30:.0f} GiB allowed: lower network.width "
                "or network.depth")

    def min_parameters(self) -> int:
        """Parameters of the trunk plus a one-unit head for a one-dimensional input (more for
        wider inputs): the input layer (2w), the square hidden layers (w² + w each: `depth` of
        them in a ResNet, `depth - 1` in an MLP) and the head (w + 1)."""
        w = self.width
        square = self.depth if self.layers == "resnet" else self.depth - 1
        return 2 * w + square * (w * w + w) + w + 1


def _initializers(kernel_init: str) -> tuple[Callable, Callable]:
    if kernel_init == "normal":  # the original: normal(stddev=0.05) for kernels and biases
        return nn.initializers.normal(0.05), nn.initializers.normal(0.05)
    return nn.initializers.lecun_normal(), nn.initializers.zeros


class ResNetDenseTrunk(nn.Module):
    """Dense(width), then depth/2 pre-activation blocks [norm→relu→dropout→Dense]×2 + skip.

    Input `[B, D]` → output `[B, width]`.
    """

    config: NetworkConfig = NetworkConfig()

    def _norm(self, x: jnp.ndarray, train: bool) -> jnp.ndarray:
        if self.config.norm == "layer":
            return nn.LayerNorm(epsilon=1e-6)(x)
        if self.config.norm == "batch":
            return nn.BatchNorm(use_running_average=not train, momentum=0.99, epsilon=1e-3)(x)
        return x

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        c = self.config
        k_init, b_init = _initializers(c.kernel_init)
        dense = lambda: nn.Dense(c.width, kernel_init=k_init, bias_init=b_init)
        x = dense()(x)
        for _ in range(c.depth // 2):
            y = x
            for _ in range(2):
                y = self._norm(y, train)
                y = nn.relu(y)
                y = nn.Dropout(c.dropout_rate, deterministic=not train)(y)
                y = dense()(y)
            x = x + y
        return x


class MLPDropoutTrunk(nn.Module):
    """`depth` × [Dense(width) → relu → dropout] (the original's MLPDropoutLayer).

    Input `[B, D]` → output `[B, width]`.
    """

    config: NetworkConfig = NetworkConfig(layers="mlp")

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        c = self.config
        k_init, b_init = _initializers(c.kernel_init)
        for _ in range(c.depth):
            x = nn.relu(nn.Dense(c.width, kernel_init=k_init, bias_init=b_init)(x))
            x = nn.Dropout(c.dropout_rate, deterministic=not train)(x)
        return x


def trunk(config: NetworkConfig) -> nn.Module:
    """The dense trunk named by `config.layers` ("resnet" or "mlp")."""
    return MLPDropoutTrunk(config) if config.layers == "mlp" else ResNetDenseTrunk(config)


class EnergyMLP(nn.Module):
    """E(o, a): concat(observation, action) → trunk → Dense(1); lower energy = better action.

    `obs [B, obs_dim]`, `act [B, act_dim]` → energies `[B]`.
    """

    config: NetworkConfig = NetworkConfig()

    @nn.compact
    def __call__(self, obs: jnp.ndarray, act: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        x = jnp.concatenate([obs, act], axis=-1)
        x = trunk(self.config)(x, train)
        k_init, b_init = _initializers(self.config.kernel_init)
        return nn.Dense(1, kernel_init=k_init, bias_init=b_init)(x)[..., 0]


class MSEMLP(nn.Module):
    """Explicit policy: observation → trunk → Dense(act_dim), in normalised action units.

    `obs [B, obs_dim]` → actions `[B, act_dim]`.
    """

    act_dim: int
    config: NetworkConfig = NetworkConfig()

    @nn.compact
    def __call__(self, obs: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        x = trunk(self.config)(obs, train)
        k_init, b_init = _initializers(self.config.kernel_init)
        return nn.Dense(self.act_dim, kernel_init=k_init, bias_init=b_init)(x)
