"""The gaze task's settings (the `task` section of `experiments/configs/gaze.py`), validated
once at the start of a run: a bad value is a `UserError` naming `task.<field>` and the value,
before any corpus, shard or checkpoint is touched."""

from __future__ import annotations

import dataclasses

from data_prep.gaze.splits import SCHEMES, scheme_folds
from experiments.configs import gaze_designs
from ibc_jax.errors import UserError

EPISODE_FRAMES = 50


def _int(name, value, low):
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise UserError(f"task.{name} must be an integer >= {low}, got {value!r}")
    return value


def _path(name, value):
    if not isinstance(value, str) or not value.strip():
        raise UserError(f"task.{name} must be a directory path, got {value!r}")
    return value


def corpus_seeds(value, field: str = "task.extra_corpus_seeds") -> tuple:
    """Extra corpus seeds (a tuple, a list, one integer or a comma-separated string) as a tuple
    of distinct integers ≥ 1; `UserError` naming `field` and the value otherwise (seed 0 draws
    the corpus' own sessions, the held-out ones among them)."""
    if isinstance(value, str):
        items = [v.strip() for v in value.split(",") if v.strip()]
    elif isinstance(value, (tuple, list)):
        items = list(value)
    else:
        items = [value]
    out = []
    for v in items:
        ok = (isinstance(v, int) and not isinstance(v, bool)) or (
            isinstance(v, str) and v.strip().isdigit())
        if not ok or int(v) < 1:
            raise UserError(f"{field}: {v!r} is not a seed >= 1 (seed 0 draws the corpus' own "
                            "sessions, the held-out ones among them)")
        if int(v) in out:
            raise UserError(f"{field}: seed {int(v)} is given twice")
        out.append(int(v))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class TaskSettings:
    """Corpus (`corpus_dir`, `num_frames` per simulated session), shards (`data_dir`, `scheme`,
    `k`, `stride` frames between episode starts, `max_gap` interpolated frames,
    `require_participants`, `folds`), which facilitator `labels` to run ("" = all), evaluation
    (`eval_episodes` per cell, 0 = all held-out episodes; `eval_seed`), outputs (`runs_dir`,
    `results_dir`), the `designs` to compare, and `extra_corpus_seeds`: each seed s ≥ 1 adds
    the 16 sessions the simulator draws with it (other conversations of the default corpus'
    seat layouts and styles, built in `<corpus_dir>_seed<s>`) to every cell's training
    episodes of the same label; the held-out episodes stay the corpus' own."""

    corpus_dir: str
    num_frames: int
    data_dir: str
    scheme: str
    k: int
    stride: int
    max_gap: int
    require_participants: bool
    folds: tuple
    labels: tuple
    eval_episodes: int
    eval_seed: int
    runs_dir: str
    results_dir: str
    designs: tuple
    extra_corpus_seeds: tuple

    @classmethod
    def from_config(cls, section) -> TaskSettings:
        d = dict(section)
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise UserError(f"task has unknown field(s) {unknown}; known: "
                            f"{sorted(f.name for f in dataclasses.fields(cls))}")
        missing = sorted({f.name for f in dataclasses.fields(cls)} - set(d))
        if missing:
            raise UserError(f"task lacks field(s) {missing} (start from "
                            "experiments/configs/gaze.py)")
        for name in ("corpus_dir", "data_dir", "runs_dir", "results_dir"):
            _path(name, d[name])
        _int("num_frames", d["num_frames"], EPISODE_FRAMES)
        _int("stride", d["stride"], 1)
        _int("max_gap", d["max_gap"], 0)
        _int("k", d["k"], 2)
        _int("eval_episodes", d["eval_episodes"], 0)  # 0: every held-out episode
        _int("eval_seed", d["eval_seed"], 0)
        if d["scheme"] not in SCHEMES:
            raise UserError(f"task.scheme must be one of {SCHEMES}, got {d['scheme']!r}")
        if not isinstance(d["require_participants"], bool):
            raise UserError("task.require_participants must be True or False, got "
                            f"{d['require_participants']!r}")
        folds = tuple(d["folds"]) if isinstance(d["folds"], (tuple, list)) else (d["folds"],)
        known = scheme_folds(d["scheme"], d["k"])
        if not folds or set(folds) - set(known):
            raise UserError(f"task.folds must be among {known} ({d['scheme']}), got "
                            f"{d['folds']!r}")
        labels = d["labels"]
        if not isinstance(labels, str):
            raise UserError(f"task.labels must be a comma-separated string, got {labels!r}")
        d.update(extra_corpus_seeds=corpus_seeds(d["extra_corpus_seeds"]), folds=folds,
                 labels=tuple(x.strip() for x in labels.split(",") if x.strip()),
                 designs=tuple(gaze_designs.names(d["designs"])))
        return cls(**d)

    def extra_corpus_dir(self, seed: int) -> str:
        """Where the simulated sessions of extra corpus `seed` are built."""
        return f"{self.corpus_dir.rstrip('/')}_seed{seed}"

    def runs_label(self, label: str) -> bool:
        """Whether cells of facilitator `label` are run ("" labels: all)."""
        return not self.labels or label in self.labels

    def data_record(self) -> dict:
        """The settings that shape an agent's training data (part of its run directory's key)."""
        return {"scheme": self.scheme, "k": self.k, "stride": self.stride,
                "max_gap": self.max_gap, "require_participants": self.require_participants}
