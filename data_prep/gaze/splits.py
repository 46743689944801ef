"""Train / test splits of the gaze corpus, always by session (never by episode).

A split scheme maps `(facilitator_type, fold)` to `(train_sessions, test_sessions)`:

* `paper_2fold`: the paper's 2-fold validation on the 7 six-person sessions — fold 0 holds out 3
  of them (train : test = 4 : 3), fold 1 holds out 2 others (5 : 2). Held-out sessions are chosen
  round-robin over facilitator types. For a type, the model trains on every session of that type
  that the fold does not hold out (its four-person sessions included) and is tested on the
  fold's held-out sessions of that type; a (type, fold) without one is left out.
* `kfold`: k folds over all sessions of each facilitator label separately (sessions sorted by
  name, shuffled with `seed`, dealt round-robin). Labels are the tables' own (a lab's
  `moderator` as well as the simulator's `teacher`); a label with fewer than k sessions is
  refused. `paper_2fold` is the simulator's scheme: it needs the paper's three types.

`single_session_folds` lists the (label, fold) cells whose model trains (or is tested) on one
session only, for a warning: such a cell measures one recording, not a facilitator.
"""

from __future__ import annotations

import numpy as np

from data_prep.gaze.table import FACILITATOR_TYPES
from ibc_jax.errors import UserError

SCHEMES = ("paper_2fold", "kfold")
PARTS = ("train", "test")


def _by_label(sessions) -> dict:
    """`{label: [(name, num_people), ...]}` over the labels present, sorted by label."""
    out = {}
    for name, num_people, ft in sorted(sessions):
        out.setdefault(ft, []).append((name, num_people))
    return dict(sorted(out.items()))


def paper_2fold(sessions) -> dict:
    """`sessions`: iterable of `(name, num_people, facilitator_type)`, the simulator's types."""
    sessions = list(sessions)
    other = sorted({ft for _, _, ft in sessions} - set(FACILITATOR_TYPES))
    if other:
        raise UserError(f"split scheme paper_2fold is the paper's, over the simulator's types "
                        f"{FACILITATOR_TYPES}; the corpus has label(s) {other}: use the kfold "
                        f"scheme for your own labels")
    six = [s for s in sorted(sessions) if s[1] == 6]
    if len(six) < 5:
        raise UserError(f"paper_2fold needs >= 5 six-person sessions, got {len(six)}")
    # Round-robin over types: order the six-person sessions type by type, interleaved.
    by_type = {ft: [s for s in six if s[2] == ft] for ft in FACILITATOR_TYPES}
    order = []
    for i in range(max(len(v) for v in by_type.values())):
        order += [v[i] for v in by_type.values() if i < len(v)]
    held = {0: {s[0] for s in order[:3]}, 1: {s[0] for s in order[3:5]}}
    splits = {}
    for fold, test in held.items():
        for ft in FACILITATOR_TYPES:
            test_ft = sorted(n for n, _, t in sessions if t == ft and n in test)
            if not test_ft:
                continue
            train_ft = sorted(n for n, _, t in sessions if t == ft and n not in test)
            splits[(ft, fold)] = (train_ft, test_ft)
    return splits


def kfold(sessions, k: int = 3, seed: int = 0) -> dict:
    """k folds per facilitator label (module doc); `{(label, fold): (train, test)}`."""
    if k < 2:
        raise UserError(f"k must be >= 2, got {k}")
    splits = {}
    for ft, items in _by_label(sessions).items():
        names = [n for n, _ in items]
        if len(names) < k:
            fix = (f"use k <= {len(names)} or record more" if len(names) >= 2
                   else "a label needs at least 2 sessions, one to train on and one to test")
            raise UserError(f"label {ft!r}: {len(names)} session(s) {names} cannot make {k} "
                            f"folds (kfold tests every session once; {fix})")
        rng = np.random.default_rng(seed)
        names = [names[i] for i in rng.permutation(len(names))]
        for fold in range(k):
            test = sorted(names[fold::k])
            splits[(ft, fold)] = (sorted(set(names) - set(test)), test)
    return splits


def make_splits(sessions, scheme: str, k: int = 3, seed: int = 0) -> dict:
    sessions = [tuple(s) for s in sessions]
    if scheme == "paper_2fold":
        splits = paper_2fold(sessions)
    elif scheme == "kfold":
        splits = kfold(sessions, k, seed)
    else:
        raise UserError(f"split scheme must be one of {SCHEMES}, got {scheme!r}")
    check_no_leak(splits)
    return splits


def single_session_folds(splits: dict) -> list[str]:
    """One warning line per `(label, fold)` cell of `splits` whose train or test set is a
    single session (its figures then describe one recording, not the label's facilitator),
    in cell order; empty when every cell has at least two of each."""
    out = []
    for (ft, fold), (train, test) in sorted(splits.items()):
        parts = [f"{part} on 1 session ({names[0]})"
                 for part, names in (("trains", train), ("is tested", test)) if len(names) == 1]
        if parts:
            out.append(f"{split_name(ft, fold, 'train')[:-len('_train')]}: "
                       f"{' and '.join(parts)}; its figures describe that recording, not "
                       f"{ft!r} facilitators in general")
    return out


def check_no_leak(splits: dict) -> None:
    """Raises if a session is both in a train and a test set of the same (type, fold)."""
    for key, (train, test) in splits.items():
        both = set(train) & set(test)
        if both:
            raise ValueError(f"split {key}: sessions {sorted(both)} in both train and test")
        if not train or not test:
            raise ValueError(f"split {key}: empty train or test set")


def scheme_folds(scheme: str, k: int = 3) -> tuple[int, ...]:
    """The folds a split scheme has: (0, 1) for `paper_2fold`, 0 … k-1 for `kfold`."""
    if scheme == "paper_2fold":
        return (0, 1)
    if scheme == "kfold":
        return tuple(range(k))
    raise ValueError(f"split scheme must be one of {SCHEMES}, got {scheme!r}")


def split_name(facilitator_type: str, fold: int, part: str) -> str:
    """The dataset split of `(facilitator_type, fold)`'s `part` ("train" or "test")."""
    if part not in PARTS:
        raise ValueError(f"part must be one of {PARTS}, got {part!r}")
    return f"{facilitator_type}_fold{fold}_{part}"
