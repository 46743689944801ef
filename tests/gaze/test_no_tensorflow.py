import os
import subprocess
import sys


def test_env_metrics_and_data_prep_do_not_import_tensorflow():
    code = ("import sys, ibc_jax.tasks.gaze.env, ibc_jax.tasks.gaze.metrics, "
            "ibc_jax.tasks.particle.gym, ibc_jax.rollout, data_prep.gaze.importers, data_prep.gaze.rttm, "
            "data_prep.gaze.windows, data_prep.gaze.splits, data_prep.gaze.stats, "
            "data_prep.gaze.signs, data_prep.gaze.recordings, data_prep.gaze.example_recordings; "
            "assert 'tensorflow' not in sys.modules, 'tensorflow imported'")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=root)
