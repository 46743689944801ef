"""Environments. Importing this package registers the gymnasium ids (`ibc_jax/Particle-v0`)."""

from ibc_jax.envs import particle_gym as _particle_gym  # noqa: F401  (registers the gym id)
