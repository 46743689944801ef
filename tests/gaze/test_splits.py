import pytest

from data_prep.gaze.simulator import CORPUS
from data_prep.gaze.splits import check_no_leak, make_splits


def test_paper_2fold():
    splits = make_splits(CORPUS, "paper_2fold")
    six = {n for n, p, _ in CORPUS if p == 6}
    held = {f: set().union(*(set(te) for (ft, ff), (_, te) in splits.items() if ff == f))
            for f in (0, 1)}
    assert len(held[0]) == 3 and len(held[1]) == 2 and held[0] <= six and held[1] <= six
    assert not held[0] & held[1]
    types = {n: ft for n, _, ft in CORPUS}
    for (ft, fold), (train, test) in splits.items():
        assert not set(train) & set(test)
        assert all(types[n] == ft for n in train + test)
        assert not set(train) & held[fold]   # no held-out session of the fold trains anywhere
    # 4 : 3 and 5 : 2 among the six-person sessions.
    assert len(six - held[0]) == 4 and len(six - held[1]) == 5


def test_kfold_by_session_per_type():
    splits = make_splits(CORPUS, "kfold", k=3, seed=1)
    for ft in ("teacher", "music_teacher", "musician"):
        tests = [set(splits[(ft, f)][1]) for f in range(3)]
        allft = {n for n, _, t in CORPUS if t == ft}
        assert set().union(*tests) == allft           # every session tested once
        assert sum(len(t) for t in tests) == len(allft)
        for f in range(3):
            assert set(splits[(ft, f)][0]) == allft - tests[f]


def test_leak_detected():
    with pytest.raises(ValueError, match="both train and test"):
        check_no_leak({("teacher", 0): (["a", "b"], ["b"])})
