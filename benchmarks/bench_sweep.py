"""Benchmark: the batched large-disturbance sweep ``pj.sweep`` against the plain ``vmap`` path,
the Numba ``prange`` comparator and ``scipy.integrate.solve_ivp``.

    python benchmarks/bench_sweep.py [--quick] [--json FILE] [--cases 4096] [--devices N]
    python benchmarks/bench_sweep.py --cases 1000000 --memory [--json FILE]   # long

Cases (``_common.parachute``, ``_common.sweep_cases``): the flat circular personnel parachute,
``kirchhoff``, Cmq = -0.08, ``mu11`` uniform in [0, 0.5] and ``mu33`` uniform in [0, 1]
(seed 0), theta0 = 30 deg, t1 = 60 s, float64, the sweep default ``paradyn_jax.solver_config.
SWEEP`` (Dopri5, rtol 1e-6, atol 1e-8, PI controller 0.4/0.3). Without ``--devices`` the script
sets no JAX flag: ``import paradyn_jax`` gives JAX one CPU device per core of the affinity mask
(``paradyn_jax.devices``), as in a user's script, and Numba runs on as many threads; with
``--devices N`` JAX gets N host devices (``jax_num_cpu_devices``; the sweep shards over them)
and the general Numba comparator N threads. The specialised kernel always runs on every core.

Measured (cases/s; compile apart, warm runs the median of repeats):

- the default call (``pj.sweep(system, cases, theta0_deg=30.0, t1=60.0)`` as the README
  shows it: no configuration, executor or device flag) against the hand-specialised Numba
  kernel (``numba_specialised.build``: the model's constants baked in, DP5(4) with the
  general comparator's controller, and again with diffrax's PI controller 0.4/0.3) on every
  core and the general comparator, all four round-robin on the same cases: cases/s of each
  and the medians of the per-round ratios (target: default call >= 1.0x the specialised
  kernel); and the agreement of the specialised kernel with the general one case for case
  (classes, damping ratio and period), beside the floor of that agreement: the general
  kernel against itself with every ``mu11`` moved by one ulp (the step sequence of a
  DP5(4) solve at rtol 1e-6 changes with the last bit of its input);

- ``pj.sweep`` (lane pool, Dopri5): first call (compile + run) and warm runs over all cases,
  round-robin with the Numba runs (each round runs both);
- ``pj.sweep(executor=VmapExecutor(...))`` (``vmap`` of ``assess_arrays``: samples every
  0.01 s, every case in lockstep) on a random subset;
- the Numba comparator (``numba_model.run_cases``: DP5(4) with the tracker fed every accepted
  step, ``prange`` over cases) over all cases;
- ``solve_ivp`` (RK45, NumPy right-hand side, dense output sampled every 0.01 s, then the same
  tracker) on a few cases;
- matched accuracy: ``pj.sweep`` with the comparator's own method (Dopri5), the same PI
  step-size controller (``pcoeff=0.4, icoeff=0.3``) and the tighter tolerance ``MATCHED_RTOL``
  (the two controllers differ, so one tolerance is not one accuracy: at 1e-6 Numba's takes more
  steps), round-robin with Numba again: the row that answers "throughput at equal or better
  accuracy" (its median, 90th-percentile and largest errors against those of Numba at 1e-6).

Compile: the seconds JAX reports (``jax.monitoring``) for tracing, lowering and XLA-compiling
during the first ``pj.sweep`` call, and, beside it, that first call minus a warm call.

Accuracy: on 256 sampled cases (64 with ``--quick``), every method's damping ratio and period against a reference
(Numba DP5 at rtol = atol = 1e-11, whose steps of a few ms make the Hermite location of the
extrema exact to ~1e-9; cross-checked against the ``vmap`` path with Dopri8 at 1e-11,
and, without ``--quick``, against the lane engine with Dopri8 at 1e-11, whose extrema sit on
its own longer steps): the largest absolute difference, the cases where one side has no value
(NaN), and the share of cases whose class agrees; the median and 90th percentile besides
the largest difference (one hard case decides the largest).

``--default-only [--repeats R]``: the default call against both specialised kernels,
round-robin (:func:`run_default_only`); nothing else.

``--profile [--lanes L] [--profile-before FILE]``: where a lane step's time goes
(:func:`run_profile`); nothing else.

``--memory`` runs ``--cases`` cases through ``pj.sweep`` (chunked by the engine) and reports
the peak resident set size (``resource.getrusage``) and the throughput; nothing else.
"""

from __future__ import annotations

import contextlib
import resource
import time

import _common
from _common import (SEED, T1, THETA0, enable_x64, interleaved, machine, parachute,
                     repeats, sweep_cases, table, timed)

# Host devices must be set before JAX computes anything: --devices N sets them here;
# without it nothing is set and ``import paradyn_jax`` applies its every-core rule.
_DEV_CHOSEN = _common.chosen_host_devices()
enable_x64()
import jax  # noqa: E402
import numpy as np  # noqa: E402

import paradyn_jax as pj  # noqa: E402
from paradyn_jax import CLASSES  # noqa: E402
from paradyn_jax.batch import LanesExecutor, VmapExecutor  # noqa: E402
from paradyn_jax.batch.engine import BURST, MAX_LANES  # noqa: E402
from paradyn_jax.solver_config import SWEEP  # noqa: E402

_N_DEV = jax.local_device_count()
#: Threads of the general Numba comparator (the specialised kernel takes every core).
_NB_THREADS = _DEV_CHOSEN or _common.available_cores()

#: The nearer-matched-accuracy row: Numba's own method (Dopri5) with the sweep's PI controller
#: at a tighter tolerance (atol scaled alike).
MATCHED_RTOL = 7e-7
MATCHED = SWEEP.replace(solver="dopri5", rtol=MATCHED_RTOL,
                        atol=MATCHED_RTOL * SWEEP.atol / SWEEP.rtol)
MATCHED_NAME = "pj.sweep (lanes) dopri5 rtol 7e-7"
#: The rows of the default call and of the specialised kernel.
DEFAULT_NAME = "pj.sweep default call"
SPEC_NAME = "numba specialised DP5"
SPEC_PID_NAME = "numba specialised DP5, PI 0.4/0.3"
#: The cross-checks of the reference: Dopri8 at rtol = atol = 1e-11.
TIGHT = SWEEP.replace(solver="dopri8", rtol=1e-11, atol=1e-11, max_steps=1_000_000)


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


@contextlib.contextmanager
def compile_events():
    """Seconds JAX spends tracing, lowering and compiling (XLA) inside the block, by event
    (``jax.monitoring``): the first call's compile measured directly, not as the first call
    minus a warm one (whose run-time noise on this machine is ~0.5 s)."""
    import jax.monitoring as mon

    acc: dict = {}
    names = ("/jax/core/compile/jaxpr_trace_duration",
             "/jax/core/compile/jaxpr_to_mlir_module_duration",
             "/jax/core/compile/backend_compile_duration")
    active = [True]

    def listen(name, secs, **_):
        if active[0] and name in names:
            key = name.rsplit("/", 1)[-1].replace("_duration", "")
            acc[key] = acc.get(key, 0.0) + secs

    mon.register_event_duration_secs_listener(listen)
    try:
        yield acc
    finally:
        active[0] = False


def class_index(names) -> np.ndarray:
    return np.array([CLASSES.index(c) for c in names])


def compare(got: dict, ref: dict, idx=None) -> dict:
    """Accuracy of ``got`` against ``ref`` (dicts of arrays over the same cases)."""
    out = {"cases": int(len(ref["damping_ratio"]))}
    for key in ("damping_ratio", "period_s"):
        a = np.asarray(got[key], float)
        b = np.asarray(ref[key], float)
        both = np.isfinite(a) & np.isfinite(b)
        out[f"{key}_max_abs_diff"] = float(np.max(np.abs(a[both] - b[both]))) if both.any() \
            else None
        out[f"{key}_median_abs_diff"] = float(np.median(np.abs(a[both] - b[both]))) \
            if both.any() else None
        out[f"{key}_p90_abs_diff"] = float(np.percentile(np.abs(a[both] - b[both]), 90)) \
            if both.any() else None
        out[f"{key}_nan_mismatch"] = int(np.sum(np.isfinite(a) != np.isfinite(b)))
    out["class_agreement"] = float(np.mean(np.asarray(got["class"]) == np.asarray(ref["class"])))
    return out


def agreement(got: dict, ref: dict) -> dict:
    """Case-for-case agreement of two runs over the same cases: classes and statuses equal,
    and the median, 90th percentile and largest differences of the damping ratio and the
    period (s). ``agrees``: every class equal and the median and 90th percentile differences
    at most 1e-6 and 1e-5 (damping ratio; period in s)."""
    out = {"cases": int(len(ref["damping_ratio"])),
           "class_equal": float(np.mean(np.asarray(got["class"]) == np.asarray(ref["class"]))),
           "status_equal": float(np.mean(np.asarray(got["status"]) == np.asarray(ref["status"]))),
           "steps_equal": float(np.mean(np.asarray(got["steps"]) == np.asarray(ref["steps"])))}
    ok = out["class_equal"] == 1.0
    for key in ("damping_ratio", "period_s"):
        a = np.asarray(got[key], float)
        b = np.asarray(ref[key], float)
        both = np.isfinite(a) & np.isfinite(b)
        d = np.abs(a[both] - b[both]) if both.any() else np.zeros(1)
        out[key] = {"median": float(np.median(d)), "p90": float(np.percentile(d, 90)),
                    "max": float(np.max(d)), "within_1e-6": float(np.mean(d <= 1e-6)),
                    "nan_mismatch": int(np.sum(np.isfinite(a) != np.isfinite(b)))}
        ok = ok and out[key]["nan_mismatch"] == 0 and out[key]["median"] <= 1e-6 \
            and out[key]["p90"] <= 1e-5
    out["agrees"] = bool(ok)
    return out


def solve_ivp_cases(system, mu11, mu33):
    """docs/model.md section 9 with solve_ivp RK45 and the tracker on 0.01 s samples."""
    import numba_model as nm
    from scipy.integrate import solve_ivp

    P = nm.params_for_cases(system, mu11=mu11, mu33=mu33)
    ts = np.linspace(0.0, T1, int(round(T1 / 0.01)) + 1)
    res = {k: [] for k in ("class", "damping_ratio", "period_s", "steps")}
    for p in P:
        y0 = nm.initial_state(p, THETA0)
        sol = solve_ivp(nm.rhs_numpy, (0.0, T1), y0, method="RK45", rtol=SWEEP.rtol,
                        atol=SWEEP.atol, args=(p,), dense_output=True)
        m = nm.metrics_from_samples(p, ts, sol.sol(ts).T, sol.success)
        res["class"].append(CLASSES[m["class"]])
        res["damping_ratio"].append(m["damping_ratio"])
        res["period_s"].append(m["period_s"])
        res["steps"].append(int(sol.nfev))
    return {k: np.asarray(v) for k, v in res.items()}


def counts(names, keys=None) -> dict:
    """How many cases have each name (of ``keys``, default those that occur)."""
    return {k: int(np.sum(names == k)) for k in (sorted(set(names)) if keys is None else keys)}


def numba_named(r: dict) -> dict:
    out = dict(r)
    out["class"] = np.asarray(CLASSES, dtype=object)[r["class"]]
    return out


def run(args) -> dict:
    import numba_model as nm

    system = parachute()
    n = args.cases
    R = repeats(args, default=3, quick=2)
    sw_cases = sweep_cases(n)
    mu11, mu33 = sw_cases["mu11"], sw_cases["mu33"]
    rng = np.random.default_rng(SEED + 1)
    n_sub = min(n, 64 if args.quick else 256)
    sub = rng.choice(n, n_sub, replace=False)
    acc_idx = sub  # 64 cases with --quick, else 256
    ivp_idx = sub[: (4 if args.quick else 16)]
    out = {"benchmark": "sweep", "machine": machine(), "cases": n, "devices": _N_DEV,
           "devices_set_by": "--devices" if _DEV_CHOSEN else "paradyn_jax.devices (no flag)",
           "device_rule": pj.devices.status()["reason"],
           "numba_threads": _NB_THREADS, "repeats": R, "t1": T1, "theta0_deg": THETA0,
           "rtol": SWEEP.rtol, "atol": SWEEP.atol, "seed": SEED, "methods": {}}
    kw = dict(theta0_deg=THETA0, t1=T1, config=SWEEP)
    sweep = pj.sweep

    # pj.sweep, lane pool, and the Numba comparator: first calls (compile), then warm runs
    # round-robin (each round runs both; the ratio is the median of the per-round ratios).
    with compile_events() as ev:
        t0 = time.perf_counter()
        fast = sweep(system, sw_cases, **kw)
        first = time.perf_counter() - t0
    nm.set_threads(_NB_THREADS)
    P = nm.params_for_cases(system, mu11=mu11, mu33=mu33)
    t0 = time.perf_counter()
    nm.run_cases(P[:2], THETA0, T1, SWEEP.rtol, SWEEP.atol)
    nb_compile = time.perf_counter() - t0
    res = {}

    def run_fast():
        res["fast"] = sweep(system, sw_cases, **kw)

    def run_numba():
        nm.set_threads(_NB_THREADS)
        res["numba"] = nm.run_cases(P, THETA0, T1, SWEEP.rtol, SWEEP.atol)

    times = interleaved({"numba": run_numba, "fast": run_fast}, repeats=R)
    fast, nb = res["fast"], numba_named(res["numba"])
    warm, nwarm = times["fast"]["median_s"], times["numba"]["median_s"]
    out["methods"]["pj.sweep (lanes)"] = {
        "cases": n, "first_call_s": first, "compile_s_est": max(first - warm, 0.0),
        "compile_s": sum(ev.values()), "compile_events_s": dict(ev),
        "run_s": warm, "samples_s": times["fast"]["samples_s"], "cases_per_s": n / warm,
        "mean_steps": float(np.mean(fast["steps"])),
        "status": counts(fast["status"])}
    out["methods"]["numba prange DP5"] = {
        "cases": n, "compile_s": nb_compile, "run_s": nwarm,
        "samples_s": times["numba"]["samples_s"], "cases_per_s": n / nwarm,
        "mean_steps": float(np.mean(nb["steps"]))}
    out["fast_over_numba_per_round"] = 1.0 / times["fast"]["ratio_to_first"]
    print(f"pj.sweep lanes: {n / warm:.0f} cases/s (first call {first:.1f} s); "
          f"numba: {n / nwarm:.0f} cases/s", flush=True)

    # The default call against the hand-specialised kernel on every core (and the general
    # comparator), round-robin: the bar of a compiled scalar loop with nothing general left.
    import numba_specialised as ns

    spec_threads = ns.set_threads()
    specs = {SPEC_NAME: ns.build(system, rtol=SWEEP.rtol, atol=SWEEP.atol, t1=T1),
             SPEC_PID_NAME: ns.build(system, rtol=SWEEP.rtol, atol=SWEEP.atol, t1=T1,
                                     controller="pid", pcoeff=SWEEP.pcoeff,
                                     icoeff=SWEEP.icoeff)}
    spec_compile = {k: v.warm() for k, v in specs.items()}
    with compile_events() as dev_ev:
        t0 = time.perf_counter()
        sweep(system, sw_cases, theta0_deg=THETA0, t1=T1)    # the README's call
        dfirst = time.perf_counter() - t0

    def run_default():
        res["default"] = sweep(system, sw_cases, theta0_deg=THETA0, t1=T1)

    def spec_runner(name):
        def run_spec():
            ns.set_threads(spec_threads)
            res[name] = specs[name].run(mu11, mu33, THETA0)
        return run_spec

    dtimes = interleaved({"default": run_default, SPEC_NAME: spec_runner(SPEC_NAME),
                          SPEC_PID_NAME: spec_runner(SPEC_PID_NAME), "numba": run_numba},
                         repeats=R)
    out["methods"][DEFAULT_NAME] = {
        "cases": n, "call": "pj.sweep(system, cases, theta0_deg=30.0, t1=60.0)",
        "first_call_s": dfirst, "compile_s": sum(dev_ev.values()),
        "run_s": dtimes["default"]["median_s"], "samples_s": dtimes["default"]["samples_s"],
        "cases_per_s": n / dtimes["default"]["median_s"],
        "mean_steps": float(np.mean(res["default"]["steps"])),
        "device": _common.device()}
    for name, k in specs.items():
        out["methods"][name] = {
            "cases": n, "compile_s": spec_compile[name], "threads": spec_threads,
            "run_s": dtimes[name]["median_s"], "samples_s": dtimes[name]["samples_s"],
            "cases_per_s": n / dtimes[name]["median_s"],
            "mean_steps": float(np.mean(res[name]["steps"])), "settings": k.settings}
    out["default_call"] = {
        name: 1.0 / _common.per_round_ratio(dtimes, "default", name)
        for name in (SPEC_NAME, SPEC_PID_NAME, "numba")}
    out["default_call"]["numba_cases_per_s_same_rounds"] = n / dtimes["numba"]["median_s"]
    out["default_call"]["specialised_over_numba"] = _common.per_round_ratio(
        dtimes, "numba", SPEC_NAME)
    out["default_call"]["bar"] = min(out["default_call"][SPEC_NAME],
                                     out["default_call"][SPEC_PID_NAME])
    spec_nb = numba_named(res[SPEC_NAME])
    nudged = nm.run_cases(nm.params_for_cases(system, mu11=np.nextafter(mu11, np.inf),
                                              mu33=mu33), THETA0, T1, SWEEP.rtol, SWEEP.atol)
    out["specialised_vs_numba"] = agreement(spec_nb, nb)
    out["specialised_vs_numba"]["floor"] = agreement(numba_named(nudged), nb)
    dev = _common.device()
    print(f"default pj.sweep call: {n / dtimes['default']['median_s']:.0f} cases/s on "
          f"{dev['device_count']} x {dev['device_kind']}; specialised Numba "
          f"{n / dtimes[SPEC_NAME]['median_s']:.0f} (PI: "
          f"{n / dtimes[SPEC_PID_NAME]['median_s']:.0f}) cases/s on {spec_threads} threads; "
          f"general Numba {n / dtimes['numba']['median_s']:.0f} cases/s; default / specialised "
          f"{out['default_call']['bar']:.2f}", flush=True)

    # Nearer-matched accuracy: the lanes with the comparator's method (Dopri5) at the tighter
    # tolerance MATCHED_RTOL (at one tolerance Numba's controller takes more steps than
    # diffrax's PID controller with Dopri5), timed round-robin with Numba.
    mkw = dict(kw, config=MATCHED)
    t0 = time.perf_counter()
    sweep(system, sw_cases, **mkw)
    mfirst = time.perf_counter() - t0

    def run_matched():
        res["matched"] = sweep(system, sw_cases, **mkw)

    mtimes = interleaved({"numba": run_numba, "matched": run_matched}, repeats=R)
    matched, mwarm = res["matched"], mtimes["matched"]["median_s"]
    out["methods"][MATCHED_NAME] = {
        "cases": n, "first_call_s": mfirst, "compile_s_est": max(mfirst - mwarm, 0.0),
        "run_s": mwarm, "samples_s": mtimes["matched"]["samples_s"], "cases_per_s": n / mwarm,
        "rtol": MATCHED.rtol, "atol": MATCHED.atol, "solver": MATCHED.solver_name,
        "controller": {"pcoeff": MATCHED.pcoeff, "icoeff": MATCHED.icoeff},
        "mean_steps": float(np.mean(matched["steps"])),
        "numba_cases_per_s_same_rounds": n / mtimes["numba"]["median_s"]}
    out["matched_over_numba_per_round"] = 1.0 / mtimes["matched"]["ratio_to_first"]

    # pj.sweep, plain vmap (on a subset).
    vcases = {"mu11": mu11[sub], "mu33": mu33[sub]}
    vchunk = min(128, n_sub)
    vmap = VmapExecutor(chunk_size=vchunk)
    t0 = time.perf_counter()
    sweep(system, {k: v[:vchunk] for k, v in vcases.items()}, executor=vmap, **kw)
    vfirst = time.perf_counter() - t0
    vwarm, vsamples, vm = timed(lambda: sweep(system, vcases, executor=vmap, **kw),
                                repeats=max(1, R - 1) if n_sub > 64 else R)
    out["methods"]["pj.sweep (vmap)"] = {
        "cases": n_sub, "chunk_size": vchunk, "first_call_s": vfirst,
        "compile_s_est": max(vfirst - vwarm * vchunk / n_sub, 0.0), "run_s": vwarm,
        "samples_s": vsamples, "cases_per_s": n_sub / vwarm,
        "mean_steps": float(np.mean(vm["steps"]))}
    print(f"pj.sweep vmap: {n_sub / vwarm:.1f} cases/s", flush=True)

    # solve_ivp.
    t0 = time.perf_counter()
    ivp = solve_ivp_cases(system, mu11[ivp_idx], mu33[ivp_idx])
    ivp_s = time.perf_counter() - t0
    out["methods"]["scipy solve_ivp RK45"] = {
        "cases": len(ivp_idx), "run_s": ivp_s, "cases_per_s": len(ivp_idx) / ivp_s,
        "mean_nfev": float(np.mean(ivp["steps"]))}
    print(f"solve_ivp: {len(ivp_idx) / ivp_s:.2f} cases/s", flush=True)

    # Reference on the sampled cases: the metrics are located on the cubic Hermite interpolant
    # of each solver step (or sample), whose error grows as h^4, so the reference needs small
    # steps as well as tight tolerances: Numba DP5 at rtol = atol = 1e-11 (steps of a few ms),
    # cross-checked against the vmap path with Dopri8 at 1e-11 (samples every
    # 0.01 s) on the first cases.
    t0 = time.perf_counter()
    ref = numba_named(nm.run_cases(P[acc_idx], THETA0, T1, 1e-11, 1e-11,
                                   max_steps=10_000_000))
    out["reference"] = {"method": "numba DP5 rtol=atol=1e-11", "cases": len(acc_idx),
                        "time_s": time.perf_counter() - t0,
                        "mean_steps": float(np.mean(ref["steps"]))}
    n_x = 8 if args.quick else 16
    t0 = time.perf_counter()
    xref = sweep(system, {"mu11": mu11[acc_idx[:n_x]], "mu33": mu33[acc_idx[:n_x]]},
                 executor=VmapExecutor(chunk_size=n_x), theta0_deg=THETA0, t1=T1,
                 config=TIGHT)
    out["reference"]["crosscheck"] = {
        "method": "pj.sweep vmap dopri8 rtol=atol=1e-11 (samples every 0.01 s)",
        "time_s": time.perf_counter() - t0,
        **compare(xref, {k: v[:n_x] for k, v in ref.items()})}
    if not args.quick:
        # The lane engine at 1e-11: tight tolerance, but the extrema are located on its own
        # (longer) Dopri8 steps.
        t0 = time.perf_counter()
        lref = sweep(system, {"mu11": mu11[acc_idx], "mu33": mu33[acc_idx]},
                     theta0_deg=THETA0, t1=T1, config=TIGHT)
        out["reference"]["lanes_dopri8_1e-11"] = {
            "time_s": time.perf_counter() - t0, "mean_steps": float(np.mean(lref["steps"])),
            **compare(lref, ref)}

    out["accuracy"] = {
        "pj.sweep (lanes)": compare({k: fast[k][acc_idx] for k in fast}, ref),
        "pj.sweep (vmap)": compare({k: vm[k][:len(acc_idx)] for k in vm}, ref),
        "numba prange DP5": compare({k: nb[k][acc_idx] for k in nb}, ref),
        DEFAULT_NAME: compare({k: res["default"][k][acc_idx] for k in res["default"]}, ref),
        **{name: compare({k: v[acc_idx] for k, v in numba_named(res[name]).items()}, ref)
           for name in (SPEC_NAME, SPEC_PID_NAME)},
        MATCHED_NAME: compare({k: matched[k][acc_idx] for k in matched}, ref),
        "scipy solve_ivp RK45": compare(ivp, {k: ref[k][:len(ivp_idx)] for k in ref}),
    }
    c = {k: v["cases_per_s"] for k, v in out["methods"].items()}
    out["ratios"] = {
        "fast_over_numba": c["pj.sweep (lanes)"] / c["numba prange DP5"],
        "vmap_over_numba": c["pj.sweep (vmap)"] / c["numba prange DP5"],
        "fast_over_vmap": c["pj.sweep (lanes)"] / c["pj.sweep (vmap)"],
        "fast_over_solve_ivp": c["pj.sweep (lanes)"] / c["scipy solve_ivp RK45"],
        "numba_over_solve_ivp": c["numba prange DP5"] / c["scipy solve_ivp RK45"],
        "default_over_specialised": out["default_call"][SPEC_NAME],
        "default_over_specialised_pid": out["default_call"][SPEC_PID_NAME],
        "specialised_over_numba": out["default_call"]["specialised_over_numba"],
    }
    out["ratios"]["matched_over_numba"] = out["matched_over_numba_per_round"]
    # "At equal or better accuracy": every error statistic of the matched row at or below
    # Numba's (largest, median and 90th percentile of both metrics; class agreement).
    ma, na = out["accuracy"][MATCHED_NAME], out["accuracy"]["numba prange DP5"]
    stats = [f"{m}_{q}_abs_diff" for m in ("damping_ratio", "period_s")
             for q in ("max", "median", "p90")]
    out["matched_accuracy_vs_numba"] = {k: ma[k] / na[k] for k in stats}
    out["matched_at_or_below_numba"] = bool(
        all(ma[k] <= na[k] for k in stats) and ma["class_agreement"] >= na["class_agreement"])
    out["targets"] = {"fast_over_numba": ">= 0.5", "fast_over_solve_ivp": ">= 200",
                      "default_over_specialised": ">= 1.0"}
    out["class_counts"] = counts(fast["class"], CLASSES)
    return out


def run_memory(args) -> dict:
    system = parachute()
    n = args.cases
    c = sweep_cases(n)
    # Warm up (compile) on one full chunk, so that the big run uses the same compiled engine
    # (same lanes, same chunk shape): the engine's lanes for large sweeps, its default chunk.
    lanes = MAX_LANES
    chunk = BURST * lanes * _N_DEV
    warm_n = min(n, chunk)
    kw = dict(theta0_deg=THETA0, t1=T1, config=SWEEP,
              executor=LanesExecutor(lanes=lanes, chunk_size=chunk))
    rss0 = peak_rss_mib()
    t0 = time.perf_counter()
    pj.sweep(system, {k: v[:warm_n] for k, v in c.items()}, **kw)
    warm_s = time.perf_counter() - t0
    rss_warm = peak_rss_mib()
    t0 = time.perf_counter()
    res = pj.sweep(system, c, progress=not args.json, **kw)
    run_s = time.perf_counter() - t0
    return {"benchmark": "sweep_memory", "machine": machine(), "cases": n, "devices": _N_DEV,
            "lanes_per_device": lanes, "chunk_size": chunk,
            "warmup_cases": warm_n, "warmup_s": warm_s, "run_s": run_s,
            "cases_per_s": n / run_s, "peak_rss_mib_before": rss0,
            "peak_rss_mib_after_warmup": rss_warm, "peak_rss_mib": peak_rss_mib(),
            "status": counts(res["status"]), "class_counts": counts(res["class"], CLASSES)}


def lane_utilisation(steps, lanes: int, burst: int, narrow: int | None,
                     tail_chunks: int = 1) -> float:
    """The share of the lane steps a pool computes that belong to a running case, from each
    case's attempted steps in queue order and the engine's schedule: idle lanes take the
    next cases at the start of each burst, a case holds its lane for whole bursts, and (with
    ``narrow``) a burst that starts with at most ``tail_chunks * narrow`` running lanes
    computes ``narrow`` lanes per ``narrow`` running lanes (rounded up)."""
    queue = list(np.asarray(steps))
    left = np.zeros(lanes, np.int64)
    busy = np.zeros(lanes, bool)
    computed, nxt = 0, 0
    while nxt < len(queue) or busy.any():
        for lane in np.flatnonzero(~busy):
            if nxt < len(queue):
                left[lane], busy[lane], nxt = queue[nxt], True, nxt + 1
        running = int(busy.sum())
        if narrow is not None and running <= tail_chunks * narrow:
            computed += burst * narrow * -(-running // narrow)
        else:
            computed += burst * lanes
        left[busy] -= burst
        busy &= left > 0
    return float(np.sum(steps)) / computed


def run_profile(args) -> dict:
    """Where a lane step's time goes (``--profile``): the engine's pieces on one device at
    ``--lanes`` lanes, each inside one compiled loop (no host dispatch, no compilation
    timed), compiled kernel by kernel and again as whole loops (the pool's XLA backend
    option, :mod:`paradyn_jax.batch.xla_backend`), process CPU time, the minimum of
    ``--repeats`` interleaved rounds: one right-hand side (``paradyn_jax.eom.
    vector_field_rows`` on rows of lanes), the solver step (6 right-hand sides and the
    stages), the step
    and the PID controller, the engine's whole step without and with the tracker's burst
    flush; and the whole sweep (``run_lanes`` on ``--cases`` cases) per attempted lane
    step and its lane utilisation (:func:`lane_utilisation`, with and without the narrow tail
    bursts), with ``--profile-before FILE`` also that of an engine module read from FILE (an
    earlier ``paradyn_jax/batch/engine.py``, e.g. ``git show REV:paradyn_jax/batch/engine.py
    > FILE``), round-robin with the current one."""
    import importlib.util

    import jax.numpy as jnp

    from paradyn_jax.aero import system_aero_pieces
    from paradyn_jax.batch import engine as E
    from paradyn_jax.eom import vector_field_rows
    from paradyn_jax.runge_kutta import control_step_lanes, end_clip_floor, explicit_step

    L, N, R = args.lanes, 320, repeats(args, default=7, quick=3)
    system = parachute()
    cases = sweep_cases(L)
    mesh = E._mesh([jax.devices()[0]])
    eng = E._Engine(system, ("mu11", "mu33"), config=SWEEP, lanes=L, theta0_deg=THETA0,
                    mesh=mesh)
    aero = system_aero_pieces(system)
    t1 = jnp.asarray(T1)
    tf = end_clip_floor(t1)
    values = {k: jnp.asarray(cases[k]) for k in ("mu11", "mu33")}
    lanes = E._Lanes(case_id=jnp.arange(L, dtype=jnp.int32), pending=jnp.zeros(L, bool),
                     status=jnp.zeros(L, jnp.int32), values=values,
                     steps=jnp.zeros(L, jnp.int32), **eng._init_lanes(values, t1, system, aero))
    lanes = lanes._replace(y=lanes.y.T, solver_state=lanes.solver_state.T)

    def rhs(lanes):
        return vector_field_rows(lanes.y, lanes.prepared, aero)

    def one_rhs(lanes):
        return jax.lax.fori_loop(0, N, lambda i, y: y + 1e-9 * vector_field_rows(
            y, lanes.prepared, aero), lanes.y)

    def stepper(control):
        def loop(lanes):
            def body(i, c):
                y, f0, t, tn, cs = c
                y1, err, fs = explicit_step(eng.tableau, lambda ti, yi: vector_field_rows(
                    yi, lanes.prepared, aero), t, y, f0, tn - t)
                if not control:
                    return y + 1e-9 * y1, fs[-1], t, tn, cs
                ctl = control_step_lanes(eng.controller, 5, t, tn, y, y1, err, cs, t1, tf)
                keep = ctl.keep  # restart at 0 s: every step a real one
                return (jnp.where(keep, y1, y), jnp.where(keep, fs[-1], f0),
                        jnp.where(keep, ctl.t, t) % 50.0, ctl.tnext % 50.0 + 1e-3,
                        ctl.controller_state)
            return jax.lax.fori_loop(0, N, body, (lanes.y, lanes.solver_state, lanes.t,
                                                  lanes.tnext, lanes.controller_state))
        return loop

    def whole(flush):
        def loop(lanes):
            def burst(i, lanes):
                c = (lanes, eng._blank_turns(L))
                c = jax.lax.fori_loop(0, eng.burst, lambda j, c: eng._step_lanes(
                    j, *c, t1, tf, 10**9, aero), c)
                tr = eng._flush_turns(c[0].tracker, c[1]) if flush else c[0].tracker
                return c[0]._replace(tracker=tr, pending=jnp.zeros(L, bool))
            return jax.lax.fori_loop(0, N // eng.burst, burst, lanes)
        return loop

    pieces = {"one right-hand side": one_rhs, "solver step (6 RHS + stages)": stepper(False),
              "step + PID controller": stepper(True), "engine step, no tracker flush":
              whole(False), "engine step": whole(True)}
    from paradyn_jax.batch.xla_backend import POOL_BACKEND_OPTIONS, backend_extra_options

    def compile_piece(f, whole_loops):
        # A fresh function each time: JAX caches a compiled program by its lowering and
        # compiler_options, which the backend options are not part of.
        with backend_extra_options(POOL_BACKEND_OPTIONS if whole_loops else None):
            return jax.jit(lambda lanes: f(lanes)).lower(lanes).compile(
                compiler_options=E._POOL_COMPILER_OPTIONS)

    compiled = {(k, whole): compile_piece(f, whole) for k, f in pieces.items()
                for whole in (False, True)}
    best = dict.fromkeys(compiled, np.inf)

    def sweep_runner(mod, n):
        c = sweep_cases(n)
        counted = {}

        def go():
            per_case = np.zeros(n, np.int64)

            def deliver(i, ch):
                per_case[i] = ch["steps"]
            mod.run_lanes(system, {"mu11": c["mu11"], "mu33": c["mu33"]}, n, deliver, t1=T1,
                          config=SWEEP, theta0_deg=THETA0, lanes=L, devices=[jax.devices()[0]])
            counted["steps"] = int(per_case.sum())
            counted["per_case"] = per_case
        return go, counted

    sweeps = {"current engine": sweep_runner(E, args.cases)}
    if args.profile_before:
        spec = importlib.util.spec_from_file_location("paradyn_jax.batch._engine_before",
                                                      args.profile_before)
        before = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(before)
        sweeps = {"engine before": sweep_runner(before, args.cases), **sweeps}
    for go, _ in sweeps.values():
        go()
    sweep_best = dict.fromkeys(sweeps, np.inf)
    for _ in range(R):
        for k, f in compiled.items():
            t0 = time.process_time()
            jax.block_until_ready(f(lanes))
            best[k] = min(best[k], time.process_time() - t0)
        for k, (go, _) in sweeps.items():
            t0 = time.process_time()
            go()
            sweep_best[k] = min(sweep_best[k], time.process_time() - t0)
    per_case = sweeps["current engine"][1]["per_case"]
    width = E.narrow_width(L)
    utilisation = {"full-width bursts only": lane_utilisation(per_case, L, E.BURST, None),
                   f"tail bursts {width} lanes wide, up to {E.TAIL_CHUNKS} in turn":
                       lane_utilisation(per_case, L, E.BURST, width, E.TAIL_CHUNKS)}
    import re
    text = compiled["engine step, no tracker flush", False].as_text()
    comps = re.split(r"\n(?=\S)", text)
    fusions = max(len(re.findall(r" fusion\(", c)) for c in comps
                  if not c.startswith("%fused"))
    return {"benchmark": "sweep_profile", "machine": machine(), "lanes": L, "steps": N,
            "ns_per_lane_step": {k: best[k, False] / N / L * 1e9 for k in pieces},
            "ns_per_lane_step_whole_loops": {k: best[k, True] / N / L * 1e9 for k in pieces},
            "step_body_fusions": fusions,
            "sweep_cases": args.cases,
            "sweep_ns_per_attempted_lane_step": {
                k: sweep_best[k] / c["steps"] * 1e9 for k, (_, c) in sweeps.items()},
            "sweep_steps_per_case": {k: c["steps"] / args.cases for k, (_, c) in
                                     sweeps.items()},
            "lane_utilisation": utilisation}


def run_default_only(args) -> dict:
    """The default call against both specialised kernels, round-robin, nothing else
    (``--default-only``): cases/s of each and the medians of the per-round ratios."""
    import numba_specialised as ns

    system = parachute()
    n = args.cases
    R = repeats(args, default=5, quick=3)
    cases = sweep_cases(n)
    threads = ns.set_threads()
    specs = {SPEC_NAME: ns.build(system, rtol=SWEEP.rtol, atol=SWEEP.atol, t1=T1),
             SPEC_PID_NAME: ns.build(system, rtol=SWEEP.rtol, atol=SWEEP.atol, t1=T1,
                                     controller="pid", pcoeff=SWEEP.pcoeff,
                                     icoeff=SWEEP.icoeff)}
    for k in specs.values():
        k.warm()
    t0 = time.perf_counter()
    pj.sweep(system, cases, theta0_deg=THETA0, t1=T1)    # the README's call
    first = time.perf_counter() - t0

    def spec_runner(name):
        def run_spec():
            ns.set_threads(threads)
            specs[name].run(cases["mu11"], cases["mu33"], THETA0)
        return run_spec

    times = interleaved({"default": lambda: pj.sweep(system, cases, theta0_deg=THETA0, t1=T1),
                         SPEC_NAME: spec_runner(SPEC_NAME),
                         SPEC_PID_NAME: spec_runner(SPEC_PID_NAME)}, repeats=R)
    return {"benchmark": "sweep_default_only", "machine": machine(), "cases": n,
            "devices": _N_DEV, "threads": threads, "repeats": R, "first_call_s": first,
            "device": _common.device(),
            "cases_per_s": {k: n / v["median_s"] for k, v in times.items()},
            "samples_s": {k: v["samples_s"] for k, v in times.items()},
            "default_over": {k: 1.0 / _common.per_round_ratio(times, "default", k)
                             for k in specs}}


def report(r: dict) -> str:
    if r["benchmark"] == "sweep_default_only":
        lines = [(f"default call against the specialised kernels, {r['cases']} cases, "
                  f"{r['repeats']} rounds (first call {r['first_call_s']:.1f} s):")]
        lines += [f"  {k:36s} {v:8.0f} cases/s" for k, v in r["cases_per_s"].items()]
        lines += [f"  default / {k}: {v:.2f} (median of per-round ratios)"
                  for k, v in r["default_over"].items()]
        met = min(r["default_over"].values()) >= 1.0
        lines.append(f"target (default call >= 1.0x the specialised kernel): "
                     f"{'met' if met else 'NOT met'}")
        return "\n".join(lines)
    if r["benchmark"] == "sweep_profile":
        lines = [f"lane-step profile, {r['lanes']} lanes on one device, process CPU time "
                 f"(min of rounds), ns per lane per step, kernel by kernel and as whole "
                 f"loops (the pool's XLA option):"]
        whole = r.get("ns_per_lane_step_whole_loops", {})
        lines += [f"  {k:32s} {v:7.0f} {whole.get(k, np.nan):7.0f}"
                  for k, v in r["ns_per_lane_step"].items()]
        lines.append(f"  fusions in the compiled step: {r['step_body_fusions']}")
        lines += [f"  whole sweep, {k} ({r['sweep_cases']} cases, "
                  f"{r['sweep_steps_per_case'][k]:.0f} attempted steps a case): {v:7.0f} ns "
                  "per attempted lane step" for k, v in
                  r["sweep_ns_per_attempted_lane_step"].items()]
        lines += [f"  lane utilisation of that sweep (running / computed lane steps), {k}: "
                  f"{v:.3f}" for k, v in r.get("lane_utilisation", {}).items()]
        return "\n".join(lines)
    if r["benchmark"] == "sweep_memory":
        return (f"{r['cases']} cases on {r['devices']} devices: {r['run_s']:.0f} s, "
                f"{r['cases_per_s']:.0f} cases/s; peak RSS {r['peak_rss_mib']:.0f} MiB "
                f"(after warm-up {r['peak_rss_mib_after_warmup']:.0f} MiB)")
    rows = []
    for name, m in r["methods"].items():
        a = r["accuracy"][name]
        comp = m.get("compile_s", m.get("compile_s_est"))
        rows.append((name, m["cases"], f"{m['cases_per_s']:.1f}",
                     f"{comp:.1f} s" if comp is not None else "-",
                     f"{a['damping_ratio_max_abs_diff']:.1e}"
                     if a["damping_ratio_max_abs_diff"] is not None else "-",
                     f"{a['period_s_max_abs_diff']:.1e}"
                     if a["period_s_max_abs_diff"] is not None else "-",
                     f"{a['damping_ratio_median_abs_diff']:.1e}"
                     if a["damping_ratio_median_abs_diff"] is not None else "-",
                     f"{a['period_s_median_abs_diff']:.1e}"
                     if a["period_s_median_abs_diff"] is not None else "-",
                     f"{a['damping_ratio_p90_abs_diff']:.1e}"
                     if a.get("damping_ratio_p90_abs_diff") is not None else "-",
                     f"{a['period_s_p90_abs_diff']:.1e}"
                     if a.get("period_s_p90_abs_diff") is not None else "-",
                     a["damping_ratio_nan_mismatch"] + a["period_s_nan_mismatch"],
                     f"{a['class_agreement']:.3f}"))
    text = table(rows, ("sweep method", "cases", "cases/s", "compile", "max|dxi|",
                        "max|dT| s", "med|dxi|", "med|dT| s", "p90|dxi|", "p90|dT| s",
                        "NaN mism.", "class agree"))
    rt = r["ratios"]
    text += (f"\nratios: fast (defaults: Dopri5, PI, rtol 1e-6)/numba {rt['fast_over_numba']:.2f} (median of "
             f"per-round ratios {r['fast_over_numba_per_round']:.2f}), "
             f"vmap/numba {rt['vmap_over_numba']:.3f}, fast/vmap {rt['fast_over_vmap']:.1f}, "
             f"fast/solve_ivp {rt['fast_over_solve_ivp']:.0f} (target >= 200)")
    dc = r.get("default_call")
    if dc:
        sm = r["methods"][SPEC_NAME]
        dev = r["methods"][DEFAULT_NAME]["device"]
        ok = dc["bar"] >= 1.0
        text += (f"\ndefault call ({r['methods'][DEFAULT_NAME]['call']}; devices: "
                 f"{r['devices_set_by']}, {dev['device_count']} x {dev['device_kind']}) "
                 f"{r['methods'][DEFAULT_NAME]['cases_per_s']:.0f} cases/s, specialised "
                 f"Numba ({sm['threads']} threads) {sm['cases_per_s']:.0f}, with PI 0.4/0.3 "
                 f"{r['methods'][SPEC_PID_NAME]['cases_per_s']:.0f}, general Numba "
                 f"{dc['numba_cases_per_s_same_rounds']:.0f} (same rounds)"
                 f"\n  default / specialised {dc[SPEC_NAME]:.2f}, / specialised PI "
                 f"{dc[SPEC_PID_NAME]:.2f}, / general {dc['numba']:.2f}; specialised / general "
                 f"{dc['specialised_over_numba']:.2f} (medians of per-round ratios); target "
                 f"(default >= 1.0x the specialised kernel): {'met' if ok else 'NOT met'}")
        ag = r["specialised_vs_numba"]

        def stats(a):
            return (f"classes equal {a['class_equal']:.3f}, steps equal {a['steps_equal']:.2f}, "
                    + ", ".join(f"|d{k}| median {a[key]['median']:.1e} p90 {a[key]['p90']:.1e} "
                                f"max {a[key]['max']:.1e}"
                                for k, key in (("xi", "damping_ratio"), ("T", "period_s"))))
        text += (f"\n  specialised vs general Numba, case for case: {stats(ag)}; agrees: "
                 f"{'yes' if ag['agrees'] else 'NO'}"
                 f"\n  floor (general vs itself, mu11 + 1 ulp): {stats(ag['floor'])}")
    lm = r["methods"].get("pj.sweep (lanes)", {})
    if "compile_events_s" in lm:
        parts = ", ".join(f"{k} {v:.2f}" for k, v in lm["compile_events_s"].items())
        met = "met" if lm["compile_s"] < 5.0 else "NOT met"
        text += (f"\npj.sweep first-call compile with an empty cache: {lm['compile_s']:.2f} s "
                 f"({parts}; target < 5 s: {met}; a later process loads the stored program, "
                 f"bench_latency.py); first call minus a warm call: {lm['compile_s_est']:.2f} s")
    if "matched_over_numba" in rt:
        ok = rt["matched_over_numba"] >= 0.5 and r.get("matched_at_or_below_numba")
        text += (f"\ntarget (>= 0.5x Numba at equal or better accuracy): "
                 f"{'met' if ok else 'NOT met'} by {MATCHED_NAME}, {rt['matched_over_numba']:.2f}")
        text += (f"\n{MATCHED_NAME} / numba: {rt['matched_over_numba']:.2f} (median of "
                 "per-round ratios; Numba's own method with a PI controller); every error "
                 "statistic at or below Numba's: "
                 f"{'yes' if r.get('matched_at_or_below_numba') else 'NO'} (ratios to Numba's: "
                 + ", ".join(f"{k.replace('_abs_diff', '')} {v:.2f}"
                             for k, v in r.get("matched_accuracy_vs_numba", {}).items()) + ")")
    ref = r["reference"]
    text += f"\nreference: {ref['method']} on {ref['cases']} cases"
    for key in ("crosscheck", "lanes_dopri8_1e-11"):
        if key in ref:
            x = ref[key]
            name = x.get("method", "pj.sweep lanes dopri8 rtol=atol=1e-11 (extrema on its steps)")
            text += (f"\n  {name} vs reference ({x['cases']} cases): "
                     f"max|dxi| {x['damping_ratio_max_abs_diff']:.1e}, "
                     f"max|dT| {x['period_s_max_abs_diff']:.1e} s, "
                     f"class agree {x['class_agreement']:.3f}")
    return text


def main(argv=None) -> int:
    def arguments(p):
        p.add_argument("--memory", action="store_true",
                       help="only run --cases cases through pj.sweep and report peak RSS")
        p.add_argument("--default-only", action="store_true",
                       help="only the default call against both specialised kernels, "
                            "round-robin (run_default_only)")
        p.add_argument("--profile", action="store_true",
                       help="only the lane-step profile (run_profile): where a step's time "
                            "goes, on one device")
        p.add_argument("--lanes", type=int, default=MAX_LANES,
                       help="lanes of the profile (default: the engine's MAX_LANES)")
        p.add_argument("--profile-before", default=None, metavar="FILE",
                       help="with --profile: also time the whole sweep with the engine "
                            "module in FILE (an earlier paradyn_jax/batch/engine.py)")
        p.add_argument("--devices", type=int, default=None,
                       help="host devices (jax_num_cpu_devices) and general Numba threads "
                            "(default: none set; paradyn_jax's rule, one per core)")

    def configs(args):
        return {"sweep": SWEEP} if args.memory or args.profile or args.default_only else {
            "sweep": SWEEP, "matched": MATCHED, "reference cross-checks": TIGHT}

    return _common.main("sweep", __doc__, lambda a: (
        run_profile(a) if a.profile else run_memory(a) if a.memory else
        run_default_only(a) if a.default_only else run(a)),
                        report, argv, configs=configs, cases=(4096, 512),
                        arguments=arguments)


if __name__ == "__main__":
    raise SystemExit(main())
