"""Benchmark: one-off runs from the command line against a plain SciPy script, fresh processes.

What a user does first: one 60 s trajectory (``paradyn simulate``) and one assessment
(``paradyn assess``), each in a fresh process, against a plain SciPy script of the same model
in a fresh process (``scipy.integrate.solve_ivp`` RK45 with the NumPy right-hand side of
``numpy_model.py``, the same tolerances, samples every 0.01 s, written with ``np.save``).
Beside them the same trajectory from a Python script (``pj.load_system``,
``pj.initial_state``, ``pj.simulate``, ``np.save``) that opts in to the compilation cache
with ``pj.enable_compilation_cache``, as a Python user would.

The commands run with the persistent compilation cache (``paradyn_jax.cache``) in a folder of
their own: the first run fills it (reported apart), the timed runs are second runs. All
three run round-robin, ``--repeats`` times; the report gives the median wall time of each and
the ratios to the SciPy script (target: <= 2x for simulate and assess), and beside them the
median CPU time (user + system) of each process, steadier than wall time on a shared machine.
The processes run with Python's default of reading and writing compiled bytecode
(``PYTHONDONTWRITEBYTECODE`` is taken out of their environment where a machine sets it).

The first ``pj.sweep`` call from Python (512 cases, the README's call), in fresh processes
that opt in to the cache with ``pj.enable_compilation_cache()``: its compile is the first
call's time minus a second, warm call's in the same process; the first process fills the
cache, the second loads from it (target: <= 3 s).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from _common import HERE, main, parachute

T1 = 60.0
RTOL, ATOL = 1e-8, 1e-10

SCIPY_SCRIPT = f"""
import sys
import numpy as np
from scipy.integrate import solve_ivp
sys.path.insert(0, {str(HERE)!r})
from numpy_model import rhs_numpy
data = np.load(sys.argv[1])
ts = np.linspace(0.0, {T1}, {int(T1 / 0.01) + 1})
sol = solve_ivp(rhs_numpy, (0.0, {T1}), data["y0"], method="RK45", t_eval=ts,
                rtol={RTOL}, atol={ATOL}, args=(data["params"],))
np.save(sys.argv[2], np.column_stack([sol.t, sol.y.T]))
"""


#: The same trajectory from Python, as the README's first example writes it, with the
#: compilation cache opted in (``pj.enable_compilation_cache``): no command line, no stored
#: program, only the persistent cache and the helpers compiled whole.
PYTHON_SCRIPT = f"""
import sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import paradyn_jax as pj
pj.enable_compilation_cache(sys.argv[1])
system = pj.load_system(sys.argv[2])
ts = np.linspace(0.0, {T1}, {int(T1 / 0.01) + 1})
sol = pj.simulate(system, pj.initial_state(system, 30.0), ts, rtol={RTOL}, atol={ATOL})
np.save(sys.argv[3], np.column_stack([ts, np.asarray(sol.ys)]))
"""


SWEEP_SCRIPT = """
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import paradyn_jax as pj
pj.enable_compilation_cache(sys.argv[1])
system = pj.load_system(sys.argv[2])
rng = np.random.default_rng(0)
cases = {"mu11": rng.uniform(0, 0.5, 512), "mu33": rng.uniform(0, 1, 512)}
sweep = pj.sweep  # its modules imported here (paradyn_jax imports them on first use)
t = time.perf_counter()
sweep(system, cases, theta0_deg=30.0, t1=60.0)
first = time.perf_counter() - t
t = time.perf_counter()
sweep(system, cases, theta0_deg=30.0, t1=60.0)
warm = time.perf_counter() - t
print(json.dumps({"first_s": first, "warm_s": warm, "compile_s": first - warm}))
"""


def _sweep_first_call(script, folder, config, env) -> dict:
    out = subprocess.run([sys.executable, script, folder, config], check=True, env=env,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _timed(cmd, env, cpu: list | None = None) -> float:
    """Wall seconds of ``cmd``; its CPU seconds (user + system) appended to ``cpu``."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if cpu is not None:
        cpu.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return wall


def run(args) -> dict:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import numba_model as nm
    import paradyn_jax as pj

    repeats = args.repeats or (2 if args.quick else 5)
    system = parachute()
    work = tempfile.mkdtemp(prefix="paradyn-latency-")
    config = os.path.join(work, "system.json")
    with open(config, "w") as f:
        json.dump(pj.to_config(system), f)
    p = nm.params_from_system(system)
    y0 = np.asarray(pj.initial_state(system, 30.0))
    np.savez(os.path.join(work, "case.npz"), params=p, y0=y0)
    script = os.path.join(work, "scipy_trajectory.py")
    with open(script, "w") as f:
        f.write(SCIPY_SCRIPT)
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": os.path.join(work, "xla"),
           "PARADYN_COMPILATION_CACHE": "1"}
    # Python's default: a second run reads compiled bytecode (some machines turn it off).
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    tol = ["--rtol", str(RTOL), "--atol", str(ATOL)]
    python_script = os.path.join(work, "python_trajectory.py")
    with open(python_script, "w") as f:
        f.write(PYTHON_SCRIPT)
    commands = {
        "scipy script (solve_ivp RK45, NumPy rhs)": [sys.executable, script,
                                                     os.path.join(work, "case.npz"),
                                                     os.path.join(work, "scipy.npy")],
        "paradyn simulate (60 s, .h5)": [sys.executable, "-m", "paradyn_jax.cli", "simulate",
                                         config, "--t1", str(T1), *tol, "--out",
                                         os.path.join(work, "traj.h5")],
        "paradyn assess (60 s)": [sys.executable, "-m", "paradyn_jax.cli", "assess", config,
                                  "--t1", str(T1), *tol],
        "python script (pj.simulate 60 s, cache on)": [
            sys.executable, python_script, os.path.join(work, "xla-python"), config,
            os.path.join(work, "python.npy")],
    }
    first = {name: _timed(cmd, env) for name, cmd in commands.items()}
    times = {name: [] for name in commands}
    cpu = {name: [] for name in commands}
    for _ in range(repeats):
        for name, cmd in commands.items():
            times[name].append(_timed(cmd, env, cpu[name]))
    # The answers agree: the SciPy trajectory against the command's (pitch angle, end state).
    import h5py

    ref = np.load(os.path.join(work, "scipy.npy"))
    with h5py.File(os.path.join(work, "traj.h5")) as f:
        ours = f["state"][...]
    err = float(np.max(np.abs(ours[-1] - ref[-1, 1:])))
    err_python = float(np.max(np.abs(np.load(os.path.join(work, "python.npy"))[-1, 1:]
                                     - ref[-1, 1:])))
    import_s = _timed([sys.executable, "-c", "import paradyn_jax"], env)
    sweep_script = os.path.join(work, "first_sweep.py")
    with open(sweep_script, "w") as f:
        f.write(SWEEP_SCRIPT)
    sweep_folder = os.path.join(work, "xla-sweep")
    sweep = {"cold_cache": _sweep_first_call(sweep_script, sweep_folder, config, env),
             "warm_cache": _sweep_first_call(sweep_script, sweep_folder, config, env)}
    return {"repeats": repeats, "first_s": first, "first_sweep": sweep,
            "median_s": {k: statistics.median(v) for k, v in times.items()},
            "median_cpu_s": {k: statistics.median(v) for k, v in cpu.items()},
            "runs_s": times, "runs_cpu_s": cpu, "load_average": os.getloadavg(),
            "end_state_max_abs_diff": err, "python_end_state_max_abs_diff": err_python,
            "import_paradyn_jax_s": import_s}


def report(r: dict) -> str:
    base = r["median_s"]["scipy script (solve_ivp RK45, NumPy rhs)"]
    cpu = r.get("median_cpu_s") or {}
    cbase = cpu.get("scipy script (solve_ivp RK45, NumPy rhs)")
    load = r.get("load_average")
    lines = [f"one-off runs, fresh processes, median of {r['repeats']} (round-robin)"
             + (f", load average {load[0]:.1f}" if load else ""),
             f"{'command':42s} {'first run':>10s} {'median':>9s} {'/ scipy':>8s} "
             f"{'CPU s':>7s} {'/ scipy':>8s}"]
    for name, med in r["median_s"].items():
        c = cpu.get(name)
        tail = f" {c:6.2f}s {c / cbase:8.2f}" if c is not None and cbase else ""
        lines.append(f"{name:42s} {r['first_s'][name]:9.2f}s {med:8.2f}s {med / base:8.2f}"
                     + tail)
    lines.append(f"import paradyn_jax alone: {r['import_paradyn_jax_s']:.2f} s; end state, "
                 f"paradyn simulate vs the SciPy script: max |diff| "
                 f"{r['end_state_max_abs_diff']:.1e} (both rtol {RTOL:g})"
                 + (f"; the Python script's {r['python_end_state_max_abs_diff']:.1e}"
                    if "python_end_state_max_abs_diff" in r else ""))
    lines.append("target: paradyn simulate and paradyn assess <= 2x the SciPy script")
    sw = r.get("first_sweep")
    if sw:
        c, w = sw["cold_cache"], sw["warm_cache"]
        lines.append(f"first pj.sweep call (512 cases, fresh process, pj.enable_compilation_"
                     f"cache()): compile {c['compile_s']:.2f} s with an empty cache, "
                     f"{w['compile_s']:.2f} s from the cache (first call {w['first_s']:.2f} s, "
                     f"warm {w['warm_s']:.2f} s); target <= 3 s: "
                     f"{'met' if w['compile_s'] <= 3.0 else 'NOT met'}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main("latency", __doc__, run, report))
