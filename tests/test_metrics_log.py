"""ibc_jax/metrics_log.py: metrics.jsonl read back, a torn last line dropped, a corrupt earlier
one named, and the log cut back to the step a run resumes from."""

import json
import logging

import pytest

from ibc_jax.errors import UserError
from ibc_jax.metrics_log import MetricsLog, read_metrics


def _write(path, lines):
    path.write_bytes(b"".join(line + b"\n" for line in lines))


def test_rows_come_back_in_order_and_blank_lines_are_skipped(tmp_path):
    path = tmp_path / "metrics.jsonl"
    _write(path, [b'{"step": 10, "train/loss": 0.5}', b"", b'{"step": 20, "train/loss": 0.25}'])
    assert read_metrics(str(path)) == [{"step": 10, "train/loss": 0.5},
                                       {"step": 20, "train/loss": 0.25}]


def test_a_torn_last_line_is_dropped_with_a_warning_naming_the_file(tmp_path, caplog):
    path = tmp_path / "metrics.jsonl"
    _write(path, [b'{"step": 10, "train/loss": 0.5}', b'{"step": 20, "train/lo'])
    with caplog.at_level(logging.WARNING):
        rows = read_metrics(str(path))
    assert rows == [{"step": 10, "train/loss": 0.5}]
    assert f"{path}: line 2 is cut off" in caplog.text


@pytest.mark.parametrize("bad, reason", [
    (b'{"step": 10', r"not a metrics row \(Expecting"),
    (b'{"loss": 1.0}', r"not a metrics row \(not a row with an integer 'step'\)"),
    (b'{"step": "10"}', r"not a metrics row \(not a row with an integer 'step'\)"),
    (b"[1, 2]", r"not a metrics row \(not a row with an integer 'step'\)"),
    (b'{"step": 1, "x": "\xff"}', r"not a metrics row"),
])
def test_a_corrupt_line_before_the_last_is_a_user_error_naming_file_and_line(tmp_path, bad,
                                                                            reason):
    path = tmp_path / "metrics.jsonl"
    _write(path, [b'{"step": 1}', bad, b'{"step": 3}'])
    with pytest.raises(UserError, match=rf"^{path}: line 2: {reason}.*; delete the line"):
        read_metrics(str(path))


def test_a_resumed_log_keeps_the_rows_up_to_its_step_then_appends(tmp_path):
    rows = [{"step": s, "train/loss": 1.0 / s} for s in (10, 20, 30)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    log = MetricsLog(str(tmp_path), resume_step=20)
    log.write(30, {"train/loss": 0.125})
    log.close()
    assert read_metrics(str(tmp_path / "metrics.jsonl")) == rows[:2] + [
        {"step": 30, "train/loss": 0.125}]


def test_without_a_directory_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    log = MetricsLog(None, resume_step=0)
    log.write(1, {"train/loss": 1.0})
    log.close()
    assert list(tmp_path.iterdir()) == []
