"""Every core by default (paradyn_jax.devices): a fresh process that imports paradyn_jax gets
one CPU device per core of its affinity mask; the opt-out and the explicit count are obeyed;
when JAX's backend started first, nothing changes and a sweep says so."""

import os
import subprocess
import sys

import pytest

from paradyn_jax.devices import available_cores

PROBE = ("import json, jax, paradyn_jax as pj; "
         "print(json.dumps([len(jax.devices('cpu')), pj.devices.status()['reason']]))")


def run(code, **env):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu", **env}, check=True)
    return out


def devices_of(**env):
    import json
    return json.loads(run(PROBE, **env).stdout.strip().splitlines()[-1])


def test_available_cores_follows_the_affinity_mask():
    assert available_cores() == len(os.sched_getaffinity(0))


def test_fresh_process_gets_one_device_per_core():
    env = {k: v for k, v in os.environ.items() if k not in ("PARADYN_CPU_DEVICES", "XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         env={**env, "JAX_PLATFORMS": "cpu"}, check=True)
    import json
    n, reason = json.loads(out.stdout.strip().splitlines()[-1])
    assert n == available_cores(), reason


@pytest.mark.parametrize("value, want", [("3", 3)])
def test_environment_variable_is_obeyed(value, want):
    n, reason = devices_of(PARADYN_CPU_DEVICES=value)
    assert n == want, reason


def test_started_backend_is_left_alone_and_the_sweep_says_so():
    if available_cores() < 2:
        pytest.skip("one core: nothing to warn about")
    code = ("import warnings, jax, jax.numpy as jnp; jnp.ones(1); "
            "jax.config.update('jax_enable_x64', True); import paradyn_jax as pj; "
            "warnings.simplefilter('error', RuntimeWarning)\n"
            "try:\n    pj.sweep(pj.personnel(), {'mu11': [0.2]}, t1=2.0)\n"
            "except RuntimeWarning as w:\n    print('WARNED', w)\n")
    out = run(code, PARADYN_CPU_DEVICES="")
    assert "WARNED sweep: running on 1 of this process's" in out.stdout
    assert "backend had started" in out.stdout
