"""The library's helpers run as one compiled program when called on values, and are traced
as written inside a trace (paradyn_jax.compiled)."""

import json
import subprocess
import sys

import jax
import numpy as np

import paradyn_jax as pj
from paradyn_jax.compiled import one_program
from paradyn_jax.eom import prepare_system
from paradyn_jax.kinematics import euler_angles

#: A fresh process counts the XLA compilations of a user's first calls. Without the
#: helpers compiled whole, each jax.numpy operation compiles on its own: 30 for the preset
#: (its release check), 57 for the release state, 22 for a trajectory, 17 for its angles.
FIRST_CALLS = r"""
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
from jax import monitoring
import numpy as np
import paradyn_jax as pj

compiles = [0]
def count(event, duration, **kwargs):
    compiles[0] += event.endswith("backend_compile_duration")
monitoring.register_event_duration_secs_listener(count)

def compiled_by(call):
    before = compiles[0]
    out = call()
    jax.block_until_ready(out)
    return out, compiles[0] - before

out = {}
system, out["preset"] = compiled_by(lambda: pj.personnel("flat_circular", Cmq=-0.08))
y0, out["release"] = compiled_by(lambda: pj.initial_state(system, 30.0, omega_B=(0.1, 0.0, 0.0)))
other = pj.replace(system, mu11=0.3)
_, out["release again"] = compiled_by(
    lambda: pj.initial_state(other, 12.0, omega_B=(0.0, 0.2, 0.0)))
sol, out["trajectory"] = compiled_by(lambda: pj.simulate(system, y0, np.linspace(0, 2, 21)))
_, out["angles"] = compiled_by(sol.euler_angles)
_, out["tilt"] = compiled_by(sol.tilt)
print(json.dumps(out))
"""


def test_a_users_first_calls_compile_one_program_each():
    run = subprocess.run([sys.executable, "-c", FIRST_CALLS], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    compiles = json.loads(run.stdout.strip().splitlines()[-1])
    # At most one each (none where the persistent cache of the test run already has it);
    # new values of the same structure compile nothing.
    for call in ("preset", "release", "angles", "tilt"):
        assert compiles[call] <= 1, (call, compiles)
    assert compiles["release again"] == 0, compiles
    # The solve's program, the few constants diffrax evaluates while it is traced, and the
    # comparison of its outcome on the host.
    assert compiles["trajectory"] <= 5, compiles


def test_inside_a_trace_the_helpers_are_traced_as_written():
    # No nested program: a jitted or differentiated caller's program is what it was.
    system = pj.personnel("flat_circular", Cmq=-0.08)

    def caller(system):
        y0 = pj.initial_state(system, 30.0)
        return prepare_system(system).inverse.lateral + euler_angles(y0[6:10])[1]

    ours = {"_release_state", "_prepared", "system_aero_pieces", "descent_speed",
            "quaternion_from_euler", "rotation_matrix", "normalize", "euler_angles"}
    for jaxpr in (jax.make_jaxpr(caller)(system),
                  jax.make_jaxpr(jax.grad(lambda mu: caller(pj.replace(system, mu11=mu))))(
                      0.2)):
        programs = {e.params.get("name") for e in jaxpr.jaxpr.eqns
                    if e.primitive.name in ("jit", "pjit")}   # jax.numpy's own are allowed
        assert not programs & ours, programs


def test_the_compiled_program_is_the_function():
    # The same numbers as the operations evaluated one by one, to rounding; numbers are
    # traced, so new values reuse the program.
    @one_program
    def release_pitch(system, theta0_deg):
        return euler_angles(pj.initial_state(system, theta0_deg)[6:10])[1]

    system = pj.personnel("flat_circular")
    with jax.disable_jit():
        by_operation = [float(release_pitch(system, th)) for th in (10.0, 25.0)]
    compiled = [float(release_pitch(system, th)) for th in (10.0, 25.0)]
    np.testing.assert_allclose(compiled, by_operation, rtol=1e-14)
    np.testing.assert_allclose(compiled, np.radians([10.0, 25.0]), rtol=1e-13)
    assert release_pitch.program._cache_size() == 1
