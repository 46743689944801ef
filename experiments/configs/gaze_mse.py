"""Explicit MSE behaviour cloning on the gaze task; `get_config("run" | "table" | "original")`,
see experiments/configs/gaze_common.py for the schedules (the task's settings: gaze.py)."""

from experiments.configs.gaze_common import agent_config


def get_config(schedule: str = "run"):
    return agent_config("mse", schedule or "run")
