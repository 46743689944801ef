"""A run's metrics: `workdir/metrics.jsonl` (one JSON row per logged step, `{"step": int,
"train/loss": ..., "eval/...": ...}`) and, when tensorboardX is installed, TensorBoard events in
`workdir/tensorboard/`.

`read_metrics` drops a torn last line (a crash mid-write) with a warning and names the file and
line of a corrupt one before it (`UserError`); `MetricsLog` cuts the file back to the step a
run resumes from, so a resumed run's rows are those an uninterrupted one would have written.
"""

from __future__ import annotations

import json
import os

from absl import logging

from ibc_jax.errors import UserError
from ibc_jax.io import atomic_write, fs_error


def read_metrics(path: str) -> list[dict]:
    """The rows of a `metrics.jsonl`. A torn last line (a job killed or out of disk space while
    writing it) is dropped with a warning naming the file; an unreadable line before the last
    one, or a row without an integer `step`, is a `UserError` naming the file and line."""
    try:
        with open(path, "rb") as f:
            lines = f.read().split(b"\n")
    except OSError as e:
        raise fs_error(e, path, "cannot read") from None
    numbered = [(i + 1, line) for i, line in enumerate(lines) if line.strip()]
    rows = []
    for k, (number, line) in enumerate(numbered):
        try:
            row = json.loads(line.decode("utf-8"))
            if not (isinstance(row, dict) and isinstance(row.get("step"), int)):
                raise ValueError("not a row with an integer 'step'")
        except (UnicodeDecodeError, ValueError) as e:
            if k == len(numbered) - 1:  # the last line: the write a crash cut off
                logging.warning("%s: line %d is cut off (a run stopped while writing it): "
                                "dropped", path, number)
                break
            reason = e.msg if isinstance(e, json.JSONDecodeError) else str(e)
            raise UserError(f"{path}: line {number}: not a metrics row ({reason}); delete the "
                            "line (or the file) to resume") from None
        rows.append(row)
    return rows


class MetricsLog:
    """`metrics.jsonl` plus TensorBoard; rows past a resumed step are dropped first."""

    def __init__(self, workdir: str | None, resume_step: int):
        self.path = os.path.join(workdir, "metrics.jsonl") if workdir else None
        self.writer = None
        if workdir is None:
            return
        if os.path.exists(self.path):
            rows = [r for r in read_metrics(self.path) if r["step"] <= resume_step]
            atomic_write(self.path, lambda f: f.writelines(json.dumps(r) + "\n" for r in rows))
        try:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(os.path.join(workdir, "tensorboard"))
        except ImportError:  # TensorBoard is optional; metrics.jsonl is always written.
            self.writer = None

    def write(self, step: int, metrics: dict[str, float]) -> None:
        if self.path is None:
            return
        try:
            with open(self.path, "a") as f:
                f.write(json.dumps({"step": step, **metrics}) + "\n")
        except OSError as e:
            raise fs_error(e, self.path) from None
        if self.writer is not None:
            for name, value in metrics.items():
                self.writer.add_scalar(name, value, step)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
