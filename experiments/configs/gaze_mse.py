"""Explicit MSE behaviour cloning on the gaze task; `get_config("run" | "table" | "original")`,
see experiments/configs/gaze_common.py for the schedules."""

from experiments.configs.gaze_common import gaze_config


def get_config(schedule: str = "run"):
    return gaze_config("mse", schedule or "run")
