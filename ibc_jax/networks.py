"""Networks of the original IBC: dense trunks (pre-activation ResNet or plain MLP + dropout), the
energy MLP and the MSE MLP.

`layers` picks the trunk as the original's `MLPEBM.layers` does: "resnet" = 'ResNetPreActivation'
(the Langevin configs), "mlp" = 'MLPDropout' (the particle DFO config).

All modules are `flax.linen` modules, i.e. pure functions of (params, inputs) once `apply`-ed.
Shapes: observations are flat vectors `[..., obs_dim]` (history already stacked), actions
`[..., act_dim]`; both already normalised by `ibc_jax.normalizers`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import flax.linen as nn
import jax.numpy as jnp

from ibc_jax.errors import UserError

Norm = Literal["none", "layer", "batch"]
NORMS = ("none", "layer", "batch")
KERNEL_INITS = ("normal", "lecun")
LAYERS = ("resnet", "mlp")


def validate_trunk(width: int, depth: int, dropout_rate: float, norm: str, kernel_init: str,
                   layers: str = "resnet") -> None:
    """Raises `UserError` naming the first bad field of a trunk configuration."""
    if layers not in LAYERS:
        raise UserError(f"network.layers must be one of {LAYERS}, got {layers!r}")
    if width <= 0:
        raise UserError(f"network.width must be positive, got {width}")
    if layers == "resnet" and (depth < 2 or depth % 2):
        raise UserError(f"network.depth must be an even number >= 2 (blocks of two layers), got {depth}")
    if layers == "mlp" and depth < 1:
        raise UserError(f"network.depth must be >= 1, got {depth}")
    if layers == "mlp" and norm != "none":
        raise UserError(f"network.norm must be 'none' with layers='mlp' (as the original), got {norm!r}")
    if not 0.0 <= dropout_rate < 1.0:
        raise UserError(f"network.dropout_rate must be in [0, 1), got {dropout_rate}")
    if norm not in NORMS:
        raise UserError(f"network.norm must be one of {NORMS}, got {norm!r}")
    if kernel_init not in KERNEL_INITS:
        raise UserError(f"network.kernel_init must be one of {KERNEL_INITS}, got {kernel_init!r}")


def _initializers(kernel_init: str) -> tuple[Callable, Callable]:
    if kernel_init == "normal":  # the original: normal(stddev=0.05) for kernels and biases
        return nn.initializers.normal(0.05), nn.initializers.normal(0.05)
    return nn.initializers.lecun_normal(), nn.initializers.zeros


class ResNetDenseTrunk(nn.Module):
    """Dense(width), then depth/2 pre-activation blocks [norm→relu→dropout→Dense]×2 + skip.

    Input `[B, D]` → output `[B, width]`.
    """

    width: int = 256
    depth: int = 2
    dropout_rate: float = 0.0
    norm: Norm = "none"
    kernel_init: str = "normal"

    def _norm(self, x: jnp.ndarray, train: bool) -> jnp.ndarray:
        if self.norm == "layer":
            return nn.LayerNorm(epsilon=1e-6)(x)
        if self.norm == "batch":
            return nn.BatchNorm(use_running_average=not train, momentum=0.99, epsilon=1e-3)(x)
        return x

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        validate_trunk(self.width, self.depth, self.dropout_rate, self.norm, self.kernel_init)
        k_init, b_init = _initializers(self.kernel_init)
        dense = lambda: nn.Dense(self.width, kernel_init=k_init, bias_init=b_init)
        x = dense()(x)
        for _ in range(self.depth // 2):
            y = x
            for _ in range(2):
                y = self._norm(y, train)
                y = nn.relu(y)
                y = nn.Dropout(self.dropout_rate, deterministic=not train)(y)
                y = dense()(y)
            x = x + y
        return x


class MLPDropoutTrunk(nn.Module):
    """`depth` × [Dense(width) → relu → dropout] (the original's MLPDropoutLayer).

    Input `[B, D]` → output `[B, width]`.
    """

    width: int = 256
    depth: int = 2
    dropout_rate: float = 0.0
    kernel_init: str = "normal"

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        k_init, b_init = _initializers(self.kernel_init)
        for _ in range(self.depth):
            x = nn.relu(nn.Dense(self.width, kernel_init=k_init, bias_init=b_init)(x))
            x = nn.Dropout(self.dropout_rate, deterministic=not train)(x)
        return x


def trunk(width: int, depth: int, dropout_rate: float, norm: str, kernel_init: str,
          layers: str) -> nn.Module:
    """The dense trunk named by `layers` ("resnet" or "mlp"), validated."""
    validate_trunk(width, depth, dropout_rate, norm, kernel_init, layers)
    if layers == "mlp":
        return MLPDropoutTrunk(width, depth, dropout_rate, kernel_init)
    return ResNetDenseTrunk(width, depth, dropout_rate, norm, kernel_init)


class EnergyMLP(nn.Module):
    """E(o, a): concat(observation, action) → trunk → Dense(1); lower energy = better action.

    `obs [B, obs_dim]`, `act [B, act_dim]` → energies `[B]`.
    """

    width: int = 256
    depth: int = 2
    dropout_rate: float = 0.0
    norm: Norm = "none"
    kernel_init: str = "normal"
    layers: str = "resnet"

    @nn.compact
    def __call__(self, obs: jnp.ndarray, act: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        x = jnp.concatenate([obs, act], axis=-1)
        x = trunk(self.width, self.depth, self.dropout_rate, self.norm, self.kernel_init,
                  self.layers)(x, train)
        k_init, b_init = _initializers(self.kernel_init)
        return nn.Dense(1, kernel_init=k_init, bias_init=b_init)(x)[..., 0]


class MSEMLP(nn.Module):
    """Explicit policy: observation → trunk → Dense(act_dim), in normalised action units.

    `obs [B, obs_dim]` → actions `[B, act_dim]`.
    """

    act_dim: int
    width: int = 256
    depth: int = 2
    dropout_rate: float = 0.1
    norm: Norm = "none"
    kernel_init: str = "normal"
    layers: str = "resnet"

    @nn.compact
    def __call__(self, obs: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        x = trunk(self.width, self.depth, self.dropout_rate, self.norm, self.kernel_init,
                  self.layers)(obs, train)
        k_init, b_init = _initializers(self.kernel_init)
        return nn.Dense(self.act_dim, kernel_init=k_init, bias_init=b_init)(x)
