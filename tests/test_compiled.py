"""The library's helpers run as one compiled program when called on values, and are traced
as written inside a trace (paradyn_jax.compiled)."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest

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


# -- the library's XLA options ---------------------------------------------------------------

def test_programs_on_values_are_compiled_with_the_librarys_options(monkeypatch):
    """On the CPU the library's programs carry :data:`CPU_COMPILER_OPTIONS` (the loop
    emitters); ``PARADYN_LOOP_EMITTERS=0`` takes them away. An option this XLA does not know
    reaches it (XLA refuses it), after which the program is compiled without options and
    gives the same numbers, and so is every later one."""
    from paradyn_jax import compiled

    if jax.default_backend() != "cpu":
        pytest.skip("the options are the CPU's")
    # An XLA without the option has refused it by now (the library then compiles without).
    assert compiled.compiler_options() == ({} if compiled._REFUSED[0] else
                                           {"xla_cpu_use_fusion_emitters": False})
    monkeypatch.setenv(compiled.LOOP_EMITTERS_ENV, "0")
    assert compiled.compiler_options() == {}
    monkeypatch.delenv(compiled.LOOP_EMITTERS_ENV)

    def halve(x):
        return 0.5 * x + 1.0

    monkeypatch.setattr(compiled, "CPU_COMPILER_OPTIONS", {"xla_cpu_no_such_option": True})
    monkeypatch.setattr(compiled, "_REFUSED", [False])
    assert float(compiled.jit(halve)(3.0)) == 2.5
    assert compiled._REFUSED == [True]                 # the option got to XLA, and was refused
    assert compiled.compiler_options() == {}
    assert float(compiled.filter_jit(halve)(5.0)) == 3.5
    lowered = jax.jit(halve).lower(7.0)
    assert float(compiled.compile_lowered(lowered)(7.0)) == 4.5
    monkeypatch.setattr(compiled, "_REFUSED", [False])
    assert float(compiled.compile_lowered(jax.jit(halve).lower(7.0))(7.0)) == 4.5
    assert compiled._REFUSED == [True]


def test_inside_a_trace_a_library_program_is_nested_without_options():
    """JAX refuses compiler options on a nested ``jax.jit``: inside ``jax.jit``, ``jax.grad``
    and ``jax.vmap`` the library's programs (here ``pj.vector_field``) are nested as plain
    jitted functions, with the numbers of the program called on values."""
    system = pj.personnel("flat_circular", Cmq=-0.08)
    y0 = pj.initial_state(system, 30.0, omega_B=(0.1, 0.2, 0.0))
    direct = np.asarray(pj.vector_field(0.0, y0, system))
    nested = np.asarray(jax.jit(lambda y: pj.vector_field(0.0, y, system))(y0))
    np.testing.assert_allclose(nested, direct, rtol=1e-14, atol=1e-14)
    batched = np.asarray(jax.vmap(lambda y: pj.vector_field(0.0, y, system))(
        np.stack([y0, y0])))
    np.testing.assert_allclose(batched, np.stack([direct, direct]), rtol=1e-14, atol=1e-14)
    g = jax.grad(lambda mu: pj.vector_field(0.0, y0, pj.replace(system, mu11=mu))[0])(0.2)
    h = 1e-6
    fd = (float(pj.vector_field(0.0, y0, pj.replace(system, mu11=0.2 + h))[0])
          - float(pj.vector_field(0.0, y0, pj.replace(system, mu11=0.2 - h))[0])) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=1e-6)


#: Where the library may call ``jax.jit`` or ``equinox.filter_jit`` itself (every other
#: program goes through paradyn_jax.compiled.jit / filter_jit, which add its options): the
#: wrappers, the export of a stored program (its StableHLO, compiled by compile_lowered) and
#: the programs compiled with compile_lowered or with their own options (the sweep's pool).
OWN_JIT_ALLOWED = {
    "paradyn_jax/compiled.py": 2,
    "paradyn_jax/exported.py": 2,
    "paradyn_jax/config.py": 1,
    "paradyn_jax/batch/engine.py": 1,
}


def test_the_library_compiles_its_programs_through_its_wrappers():
    import ast
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    found = {}
    for path in sorted([*root.glob("paradyn_jax/**/*.py"), *root.glob("fit/*.py")]):
        n = sum(isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and (node.value.id, node.attr) in (("jax", "jit"), ("eqx", "filter_jit"))
                for node in ast.walk(ast.parse(path.read_text())))
        if n:
            found[path.relative_to(root).as_posix()] = n
    assert found == OWN_JIT_ALLOWED, found


def test_a_trace_the_trace_state_misses_still_nests_the_program(monkeypatch):
    """Where JAX's trace state cannot be read (another JAX version), a library program
    called with constants inside a ``jax.jit`` is first tried with its options; JAX refuses
    options on a nested ``jax.jit``, and the program is nested without them."""
    from paradyn_jax import compiled

    monkeypatch.setattr(compiled, "_outside_any_trace", lambda args, kwargs: True)

    def cube(x):
        return x ** 3

    program = compiled.jit(cube)
    assert float(jax.jit(lambda y: program(2.0) + y)(1.0)) == 9.0
    assert float(program(3.0)) == 27.0
