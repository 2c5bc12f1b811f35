"""Benchmark: one 60 s trajectory of the flat circular personnel parachute (Cmq = -0.08,
theta0 = 30 deg, rtol 1e-6, atol 1e-8) with ``pj.simulate`` (Tsit5, Dopri5) against the Numba
Dormand-Prince 5(4) comparator and ``scipy.integrate.solve_ivp`` (RK45, NumPy right-hand side).

    python benchmarks/bench_trajectory.py [--quick] [--json FILE]

Compile time is reported apart; run times are medians of round-robin repeats (every round runs
each method once; ``time / tsit5`` is the median over rounds of the per-round ratio). Accuracy: the final state at 60 s
against a reference at rtol = atol = 1e-11 (``pj.simulate`` with Dopri8, cross-checked against
``solve_ivp`` DOP853 at the same tolerance): the largest absolute error over the 13 states and
the error in theta (deg).
"""

from __future__ import annotations

import time

import _common
from _common import (aot_compile, enable_x64, fmt_time, interleaved, machine, parachute,
                     repeats, table)

jax = enable_x64()
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import paradyn_jax as pj  # noqa: E402
from paradyn_jax.kinematics import pitch  # noqa: E402

T1 = 60.0
#: The timed solves (Tsit5, and Dopri5 with the same controller) and the reference.
CONFIGS = {"tsit5": pj.SolverConfig("tsit5", rtol=1e-6, atol=1e-8, max_steps=1_000_000)}
CONFIGS["dopri5"] = CONFIGS["tsit5"].replace(solver="dopri5")
REFERENCE = CONFIGS["tsit5"].replace(solver="dopri8", rtol=1e-11, atol=1e-11)
RTOL, ATOL = CONFIGS["tsit5"].rtol, CONFIGS["tsit5"].atol  # of the comparators too


def theta_deg(y):
    return float(np.degrees(pitch(jnp.asarray(y[6:10]))))


def errors(y, ref):
    return {"max_abs_err": float(np.max(np.abs(y - ref))),
            "theta_err_deg": float(abs(theta_deg(y) - theta_deg(ref)))}


def run(args) -> dict:
    import numba_model as nm
    from scipy.integrate import solve_ivp

    R = repeats(args)
    system = parachute()
    y0 = pj.initial_state(system, 30.0)
    ts = jnp.array([0.0, T1])
    p = nm.params_from_system(system)
    y0n = np.asarray(y0)

    def solve_jax(config):
        def f(system, y0):
            sol = pj.simulate(system, y0, ts, config=config)
            return sol.ys[-1], sol.num_steps, sol.num_accepted_steps
        return jax.jit(f)

    t0 = time.perf_counter()
    ref = np.asarray(solve_jax(REFERENCE)(system, y0)[0])
    t_ref = time.perf_counter() - t0
    ref_scipy = solve_ivp(nm.rhs_numpy, (0.0, T1), y0n, method="DOP853", rtol=1e-11,
                          atol=1e-11, args=(p,)).y[:, -1] if not args.quick else None
    out = {"benchmark": "trajectory", "machine": machine(), "repeats": R, "t1": T1,
           "rtol": RTOL, "atol": ATOL, "reference": "pj.simulate dopri8 rtol=atol=1e-11",
           "reference_time_s": t_ref, "methods": {}}
    if ref_scipy is not None:
        out["reference_vs_scipy_dop853_max_abs"] = float(np.max(np.abs(ref - ref_scipy)))

    fns, compile_s = {}, {}
    for solver, config in CONFIGS.items():
        fn = solve_jax(config)
        _, compile_s[solver] = aot_compile(fn, system, y0)
        fn(system, y0)  # warm the jit cache
        fns[f"pj.simulate {solver}"] = lambda fn=fn: fn(system, y0)
    t0 = time.perf_counter()
    nm.solve(p, y0n, np.array([0.0, T1]), rtol=RTOL, atol=ATOL)
    compile_s["numba"] = time.perf_counter() - t0
    fns["numba DP5(4)"] = lambda: nm.solve(p, y0n, np.array([0.0, T1]), rtol=RTOL, atol=ATOL)

    def scipy_run():
        return solve_ivp(nm.rhs_numpy, (0.0, T1), y0n, method="RK45", rtol=RTOL, atol=ATOL,
                         args=(p,))

    scipy_run()
    fns["scipy solve_ivp RK45"] = scipy_run
    # Round-robin timing: every round runs each method once (ratios per round).
    times = interleaved(fns, repeats=R)

    for solver in CONFIGS:
        name = f"pj.simulate {solver}"
        y, steps, acc = fns[name]()
        out["methods"][name] = {
            "run_s": times[name]["median_s"], "compile_s": compile_s[solver],
            "samples_s": times[name]["samples_s"], "steps": int(steps), "accepted": int(acc),
            "time_vs_tsit5": times[name]["ratio_to_first"], **errors(np.asarray(y), ref)}
    ys, status, counts = fns["numba DP5(4)"]()
    name = "numba DP5(4)"
    out["methods"][name] = {"run_s": times[name]["median_s"], "compile_s": compile_s["numba"],
                            "samples_s": times[name]["samples_s"], "steps": counts[0],
                            "accepted": counts[1], "time_vs_tsit5": times[name]["ratio_to_first"],
                            **errors(ys[-1], ref)}
    sol = scipy_run()
    name = "scipy solve_ivp RK45"
    out["methods"][name] = {
        "run_s": times[name]["median_s"], "compile_s": 0.0,
        "samples_s": times[name]["samples_s"], "steps": None, "nfev": int(sol.nfev),
        "time_vs_tsit5": times[name]["ratio_to_first"], **errors(sol.y[:, -1], ref)}
    return out


def report(r: dict) -> str:
    rows = []
    for name, m in r["methods"].items():
        steps = m["steps"] if m["steps"] is not None else f"{m['nfev']} fev"
        rows.append((name, fmt_time(m["run_s"]), fmt_time(m["compile_s"]) if m["compile_s"]
                     else "-", steps, f"{m['max_abs_err']:.1e}", f"{m['theta_err_deg']:.1e}",
                     f"{m['time_vs_tsit5']:.2f}"))
    text = table(rows, ("60 s trajectory", "run (median)", "compile", "steps",
                        "final max|err|", "theta err deg", "time / tsit5"))
    if "reference_vs_scipy_dop853_max_abs" in r:
        text += (f"\nreference ({r['reference']}) vs solve_ivp DOP853 at 1e-11: "
                 f"{r['reference_vs_scipy_dop853_max_abs']:.1e}")
    return text


def main(argv=None) -> int:
    return _common.main("trajectory", __doc__, run, report, argv,
                        configs={**CONFIGS, "reference": REFERENCE})


if __name__ == "__main__":
    raise SystemExit(main())
