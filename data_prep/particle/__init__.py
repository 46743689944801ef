"""Particle demonstrations: collection by rollout (`collect`), the TFDS builder and reader (`tfds`)."""
