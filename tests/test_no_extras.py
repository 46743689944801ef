"""The library installs with jax / flax / optax / orbax / numpy only (`pip install ibc-jax`):
with every extra's package made unimportable, `ibc_jax` imports, the README's library example
trains and acts, and the bimodal demo trains both models (it skips its plot)."""

import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXTRAS = ("tensorflow", "tensorflow_datasets", "cv2", "gymnasium", "ml_collections",
          "matplotlib", "tqdm", "tensorboardX")

SCRIPT = textwrap.dedent("""
    import importlib.abc, runpy, sys

    BLOCKED = {blocked!r}

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is not installed (blocked by the test)")

    sys.meta_path.insert(0, Block())
    import jax, numpy as np
    import ibc_jax, ibc_jax.rollout, ibc_jax.tasks.gaze.env, ibc_jax.tasks.gaze.evaluation
    import ibc_jax.tasks.particle.env
    from ibc_jax.agents import IBCAgent, IBCConfig, MSEAgent, MSEConfig, NetworkConfig
    from ibc_jax.normalizers import fit_normalization
    from ibc_jax.training import TrainConfig, train

    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (256, 3)).astype(np.float32)
    act = np.tanh(obs[:, :2]).astype(np.float32)
    data = {{"observation": obs, "action": act}}
    for agent in (IBCAgent(IBCConfig(network=NetworkConfig(32, 2)), 3, 2),
                  MSEAgent(MSEConfig(network=NetworkConfig(32, 2)), 3, 2)):
        norm = fit_normalization(obs, act, -1.0, 1.0, agent.action_norm)
        state, history = train(agent, agent.init(jax.random.key(0), norm), data,
                               TrainConfig(num_steps=20, batch_size=32, log_every=10,
                                           checkpoint_every=0))
        a = jax.jit(agent.act)(state, obs[0], jax.random.key(1))
        assert a.shape == (2,) and np.isfinite(np.asarray(a)).all() and len(history) == 2
    print("library example ok", flush=True)
    if {demo!r}:
        sys.argv = ["demo_bimodal", "--steps=30", "--out={out}"]
        try:                                  # absl's app.run ends the process with sys.exit
            runpy.run_module("experiments.demo_bimodal", run_name="__main__")
        except SystemExit as e:
            assert e.code in (0, None), e.code
        print("demo ok")
""")


def _run(tmp_path, demo: bool):
    out = tmp_path / "bimodal.png"
    code = SCRIPT.format(blocked=EXTRAS, out=str(out), demo=demo)
    env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "library example ok" in r.stdout and "Traceback" not in r.stderr
    return r, out


def test_the_library_trains_and_acts_without_the_extras(tmp_path):
    _run(tmp_path, demo=False)


@pytest.mark.slow
def test_the_bimodal_demo_runs_without_the_extras(tmp_path):
    r, out = _run(tmp_path, demo=True)
    assert "demo ok" in r.stdout
    assert "IBC:" in r.stdout and "MSE:" in r.stdout and "of predictions" in r.stdout
    assert "no plot: matplotlib is not installed" in r.stdout and not out.exists()
