"""Host CPU cores as JAX devices (ibc_jax.devices): each case in a fresh process, since JAX
fixes its CPU device count when its backends start."""

import os
import subprocess
import sys
import textwrap

import pytest

from ibc_jax import devices
from ibc_jax.errors import UserError


def _run(script: str, **env_extra) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env.update(JAX_PLATFORMS="cpu", **env_extra)
    result = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout + result.stderr


def test_default_is_one_device_per_usable_core():
    out = _run("""
        import jax
        from ibc_jax import devices
        n = devices.use_cpu_cores_as_devices()
        assert n == devices.usable_cores() == len(jax.devices("cpu")), (n, jax.devices())
        print("OK")
    """)
    assert "OK" in out


def test_count_is_set_and_cannot_change_once_jax_started():
    out = _run("""
        import jax, jax.numpy as jnp
        from ibc_jax import devices
        assert devices.use_cpu_cores_as_devices(3) == 3
        jnp.zeros(2).block_until_ready()  # backends start here
        assert len(jax.devices("cpu")) == 3
        assert devices.use_cpu_cores_as_devices(2) == 3  # too late: kept, with a warning
        print("OK")
    """)
    assert "OK" in out
    assert "already started with 3 CPU device(s)" in out


@pytest.mark.parametrize("env", [{"XLA_FLAGS": "--xla_force_host_platform_device_count=5"},
                                 {"JAX_NUM_CPU_DEVICES": "5"}])
def test_a_count_the_user_set_wins(env):
    out = _run("""
        import jax
        from ibc_jax import devices
        assert devices.use_cpu_cores_as_devices(2) == 5
        assert len(jax.devices("cpu")) == 5, jax.devices()
        print("OK")
    """, **env)
    assert "OK" in out


def test_negative_count_is_a_user_error():
    with pytest.raises(UserError, match="the CPU device count must be >= 0.*got -1"):
        devices.use_cpu_cores_as_devices(-1)
    with pytest.raises(UserError, match="^--cpu_devices must be >= 0"):
        devices.use_cpu_cores_as_devices(-2, "--cpu_devices")


def test_cpu_model_is_the_cpuinfo_model_name_else_the_platforms(tmp_path, monkeypatch):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 9B14\n"
                    "processor\t: 1\nmodel name\t: AMD EPYC 9B14\n")
    assert devices.cpu_model(str(info)) == "AMD EPYC 9B14"
    monkeypatch.setattr(devices.platform, "processor", lambda: "")
    monkeypatch.setattr(devices.platform, "machine", lambda: "x86_64")
    assert devices.cpu_model(str(tmp_path / "missing")) == "x86_64"
    info.write_text("processor\t: 0\nvendor_id\t: GenuineIntel\n")      # names no model
    assert devices.cpu_model(str(info)) == "x86_64"
    if os.path.exists("/proc/cpuinfo"):                                  # this machine's, by hand
        names = [ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                 if ln.startswith("model name")]
        assert devices.cpu_model() == (names[0] if names else "x86_64")
