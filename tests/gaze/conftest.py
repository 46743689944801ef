import numpy as np
import pytest

from data_prep.gaze.table import GazeTable


def small_table(t=8, p=4, name="tiny"):
    """A hand-made table: yaw[t, i] = 0.01 t + 0.1 i, pitch[t, i] = -0.02 t + 0.05 i."""
    tt, ii = np.meshgrid(np.arange(t), np.arange(p), indexing="ij")
    return GazeTable(
        yaw=0.01 * tt + 0.1 * ii, pitch=-0.02 * tt + 0.05 * ii, valid=np.ones((t, p), bool),
        confidence=np.full((t, p), 0.9), fps=30.0, facilitator_person=0,
        facilitator_type="teacher", seat_azimuths_rad=np.linspace(0, 2 * np.pi, p,
                                                                  endpoint=False) - 0.0,
        source="test", name=name)


@pytest.fixture
def table():
    return small_table()
