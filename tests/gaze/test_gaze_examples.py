"""One episode as a TFDS example (`data_prep.gaze.examples`): the keys, the feature layout and
the values against `make_episodes` on the same table, with speech and without."""

import dataclasses

import numpy as np
import pytest

from data_prep.gaze.examples import EpisodeSettings, session_examples
from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.table import write_table
from data_prep.gaze.windows import make_episodes
from ibc_jax.tasks.gaze.episodes import EPISODE_LENGTH, MAX_PARTICIPANTS, SPEAKING_DIM

SETTINGS = EpisodeSettings(stride=25, max_gap=5, require_participants=True)


@pytest.fixture(scope="module")
def table():
    table, _ = simulate_session(SimConfig(num_people=4, num_frames=300, facilitator_type="teacher"),
                                seed=3, name="s3")
    return table


def _write(table, tmp_path, name):
    write_table(table, str(tmp_path / f"{name}.csv"))
    return list(session_examples(str(tmp_path), name, SETTINGS))


def test_every_episode_of_the_table_is_one_example_with_its_values(table, tmp_path):
    examples = _write(table, tmp_path, "s3_teacher")
    eps, _ = make_episodes(table, stride=SETTINGS.stride, max_gap=SETTINGS.max_gap,
                           require_participants=SETTINGS.require_participants)
    assert len(examples) == len(eps) > 3
    keys = [k for k, _ in examples]
    assert keys == [f"s3_teacher_{int(s):06d}" for s in eps.start]
    assert len(set(keys)) == len(keys)
    for i, (_, ex) in enumerate(examples):
        assert ex["fac"].shape == ex["vel"].shape == (EPISODE_LENGTH, 2)
        assert ex["participants"].shape == ex["faces"].shape == (EPISODE_LENGTH, MAX_PARTICIPANTS, 2)
        assert ex["valid"].shape == (EPISODE_LENGTH, MAX_PARTICIPANTS)
        assert ex["speaking"].shape == (EPISODE_LENGTH, SPEAKING_DIM)
        assert all(ex[k].dtype == np.float32 for k in
                   ("fac", "vel", "participants", "mask", "valid", "speaking", "faces"))
        # float32 of the written table's float64 values: equal to 1e-6 rad, not bit for bit
        np.testing.assert_allclose(ex["fac"], eps.fac[i], atol=1e-6)
        np.testing.assert_allclose(ex["vel"], eps.vel[i], atol=1e-4)
        np.testing.assert_array_equal(ex["mask"], eps.mask[i])
        assert ex["start"] == int(eps.start[i]) and ex["fps"] == pytest.approx(eps.fps)
        assert ex["session"] == "s3_teacher" and ex["facilitator_type"] == "teacher"
        assert ex["speaking_known"] is True
        np.testing.assert_array_equal(ex["speaking"], eps.speaking[i])
    # four people, the facilitator and three participants: the last two slots are padding
    assert all(ex["mask"].tolist() == [1, 1, 1, 0, 0] for _, ex in examples)


def test_a_table_without_speech_gives_zeros_flagged_unknown(table, tmp_path):
    examples = _write(dataclasses.replace(table, speaking=None), tmp_path, "quiet")
    assert examples
    for _, ex in examples:
        assert ex["speaking_known"] is False
        assert not ex["speaking"].any() and ex["speaking"].shape == (EPISODE_LENGTH, SPEAKING_DIM)
