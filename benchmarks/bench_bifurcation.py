"""Benchmark: a one-parameter branch of steady descents with its Hopf points, and one
periodic orbit by shooting (docs/stability-maps.md).

Targets (this 2-core machine): the branch of the benchmark parachute in ``mu33`` over
[0, 1] with its Hopf points located exactly <= 30 s; one planar periodic orbit (the cycle a
30 deg release settles on at ``mu33 = 0.6``: the settling simulation, then Newton on the
shooting equations with the monodromy) <= 10 s. Each is reported three ways against its
target:

- **first call**: a process's first call, which traces and compiles its programs (JAX's
  persistent compilation cache on, in a new empty folder, so nothing is loaded);
- **cached first call**: the first call of a second, fresh process with the same cache
  folder, as a second run of ``paradyn bifurcation`` (the command lines turn the cache on,
  ``paradyn_jax/cache.py``): the programs are traced again but loaded, not compiled;
- **warm**: the median of ``--repeats`` calls once compiled.

First calls are given in wall and CPU seconds (the machine is shared: the CPU time is what
the call itself used). Accuracy beside speed: ``|Re lambda|`` at the Hopf points, the
shooting residual and the distance of the trivial Floquet multiplier from 1.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from _common import block, main, parachute, repeats, timed  # noqa: F401

NAME, LO, HI = "mu33", 0.0, 1.0
CYCLE_MU33 = 0.6
BRANCH_TARGET_S, ORBIT_TARGET_S = 30.0, 10.0
#: The option that makes the script the second, cached process (internal).
CHILD = "--cached-child"


def _first(fn):
    """Wall and CPU seconds of a first call, and its result."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = block(fn())
    return time.perf_counter() - t0, time.process_time() - c0, out


def _calls():
    """The two timed calls, on a system built (and its loading compiled) beforehand."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import paradyn_jax as pj

    system = parachute()
    cyc = pj.replace(system, mu33=CYCLE_MU33)
    return (lambda: pj.hopf_points(system, NAME, LO, HI),
            lambda: pj.periodic_orbit(cyc, theta0_deg=30.0, planar=True, t_settle=120.0))


def _child(folder: str) -> None:
    """The second process: the first calls with the cache folder of the first process;
    prints one JSON line."""
    from paradyn_jax.cache import enable_compilation_cache

    enable_compilation_cache(folder)
    branch, orbit = _calls()
    b = _first(branch)
    o = _first(orbit)
    print(json.dumps({"branch": b[:2], "orbit": o[:2]}))


def run(args) -> dict:
    import numpy as np

    from paradyn_jax.cache import enable_compilation_cache
    from paradyn_jax.stability.periodic import SHOOTING

    n = repeats(args, default=3, quick=1)
    folder = tempfile.mkdtemp(prefix="bench-bifurcation-xla-")
    enable_compilation_cache(folder)
    branch, orbit = _calls()
    first_branch, cpu_branch, hopf = _first(branch)
    first_orbit, cpu_orbit, o = _first(orbit)
    branch_s, _, _ = timed(branch, repeats=n)
    orbit_s, _, _ = timed(orbit, repeats=n)
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=folder)
    child = subprocess.run([sys.executable, os.path.abspath(__file__), CHILD, folder],
                           capture_output=True, text=True, env=env, check=True)
    cached = json.loads(child.stdout.strip().splitlines()[-1])

    def record(first, cpu, cached, warm, target):
        return {"first_call_s": first, "first_call_cpu_s": cpu, "cached_first_call_s": cached[0],
                "cached_first_call_cpu_s": cached[1], "median_s": warm, "target_s": target,
                "first_call_meets_target": first <= target,
                "cached_first_call_meets_target": cached[0] <= target,
                "warm_meets_target": warm <= target}

    return {
        "branch": {**record(first_branch, cpu_branch, cached["branch"], branch_s,
                            BRANCH_TARGET_S),
                   "hopf_points": [{"value": h["value"], "omega_rad_s": h["omega_rad_s"],
                                    "mode": h["mode"], "plane": h["plane"],
                                    "abs_re_lambda": abs(h["eigenvalue"][0])} for h in hopf]},
        "orbit": {**record(first_orbit, cpu_orbit, cached["orbit"], orbit_s, ORBIT_TARGET_S),
                  "mu33": CYCLE_MU33, "period_s": o.period_s,
                  "amplitude_deg": o.amplitude_deg, "residual": o.residual,
                  "trivial_multiplier_error": float(np.min(np.abs(o.floquet_multipliers - 1))),
                  "stable": o.stable, "stable_3d": o.stable_3d,
                  "shooting_config": repr(SHOOTING)},
    }


def _against(r: dict) -> str:
    def mark(ok):
        return "meets" if ok else "MISSES"

    return (f"first call {r['first_call_s']:.1f} s (cpu {r['first_call_cpu_s']:.1f} s, "
            f"{mark(r['first_call_meets_target'])}); cached first call "
            f"{r['cached_first_call_s']:.1f} s (cpu {r['cached_first_call_cpu_s']:.1f} s, "
            f"{mark(r['cached_first_call_meets_target'])}); warm {r['median_s']:.2f} s "
            f"({mark(r['warm_meets_target'])}); target {r['target_s']:g} s")


def report(r: dict) -> str:
    b, o = r["branch"], r["orbit"]
    lines = [f"branch of {NAME} in [{LO:g}, {HI:g}] with Hopf points: {_against(b)}"]
    for h in b["hopf_points"]:
        lines.append(f"  Hopf {NAME} = {h['value']:.6f} ({h['mode']}, {h['plane']}), omega "
                     f"{h['omega_rad_s']:.4f} rad/s, |Re lambda| {h['abs_re_lambda']:.1e}")
    lines.append(f"periodic orbit at mu33 {o['mu33']:g}: {_against(o)}")
    lines.append(f"  period {o['period_s']:.4f} s, amplitude {o['amplitude_deg']:.3f} deg, "
                 f"residual {o['residual']:.1e}, |mu_trivial - 1| "
                 f"{o['trivial_multiplier_error']:.1e}, stable in the plane {o['stable']}, "
                 f"in 3-D {o['stable_3d']}")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == CHILD:
        _child(sys.argv[2])
        sys.exit(0)
    from paradyn_jax.solver_config import TRAJECTORY
    from paradyn_jax.stability.periodic import SHOOTING

    sys.exit(main("bifurcation", __doc__, run, report,
                  configs={"shooting": SHOOTING, "settling": TRAJECTORY}))
