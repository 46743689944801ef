"""`experiments/gpu_check.py` at tiny sizes on the CPU (where both sides are the CPU: the same
numbers), so the script a GPU machine runs is known to work end to end."""
import json
import os
import subprocess
import sys

import pytest

from experiments import gpu_check


@pytest.mark.slow
def test_tiny_check_runs_on_the_cpu(tmp_path):
    out = tmp_path / "gpu_check.json"
    r = subprocess.run([sys.executable, "-m", "experiments.gpu_check", "--tiny", f"--out={out}"],
                       capture_output=True, text=True, timeout=600,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "no accelerator: the CPU against itself" in r.stdout
    report = json.loads(out.read_text())
    lc, tr, ro = report["l2cs"], report["train"], report["rollout"]
    assert lc["faces"] == 6 and set(lc["faces_per_s"]) == {"accelerator", "accelerator_highest",
                                                          "cpu"}
    assert all(v > 0 for v in lc["faces_per_s"].values())
    # The same device on both sides: the same angles, losses and trajectories.
    assert lc["max_abs_diff_deg"] == {"accelerator": 0.0, "accelerator_highest": 0.0}
    assert tr["max_rel_loss_diff"] == 0.0 and all(v > 0 for v in tr["steps_per_s"].values())
    assert ro["max_abs_diff_rad"] == 0.0 and ro["episodes"] == 4
    assert ro["asm"]["accelerator"] == ro["asm"]["cpu"]


def test_bad_sizes_are_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "experiments.gpu_check", "--tiny", "--faces=0",
                        f"--out={tmp_path / 'o.json'}"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1] == (
        "error: --faces must be >= 1, got 0")
    assert gpu_check.CheckSettings.tiny().l2cs_arch == "tiny"
