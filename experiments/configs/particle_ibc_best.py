"""IBC 'best' particle configuration: 2048 × 2, otherwise as `particle_ibc_langevin`."""

from experiments.configs import particle_ibc_langevin


def get_config(schedule=None):
    c = particle_ibc_langevin.get_config(schedule)
    if c.schedule != "tiny":
        c.network.width = 2048
    if c.schedule == "original":
        c.eval.num_episodes = 50
    return c
