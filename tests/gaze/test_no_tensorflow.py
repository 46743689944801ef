import os
import subprocess
import sys


def test_env_metrics_and_data_prep_do_not_import_tensorflow():
    code = ("import sys, ibc_jax.envs.gaze, ibc_jax.metrics, data_prep.importers, "
            "data_prep.splits, data_prep.gaze_stats; "
            "assert 'tensorflow' not in sys.modules, 'tensorflow imported'")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=root)
