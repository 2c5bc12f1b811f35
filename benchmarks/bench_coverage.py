"""Benchmark: do the reported standard deviations cover the truth? And the identification
targets for drops as they are flown (inertial unit and GPS, no attitude, no initial state,
unknown wind).

For each condition, ``--drops`` synthetic drops (different noise, biases and release seeds)
are fitted and the fraction of estimates within 2 and 3 sigma of the truth is counted:

- ``calm``: the model itself in calm air, output-error method (the default);
- ``turbulent``: a smooth random force and moment on the body (``fit.synthesize(...,
  turbulence=LEVEL)``), fitted with the output-error method and, where the filter-error
  method is available (``FitOptions(process_noise=True)``), with it;
- ``aero``: the drops made with an aerodynamic table 5 % different from the preset (C_N
  scaled by 1.05, C_T by 0.97), fitted with the preset: model error.

Targets (issue: identification from drops as they are flown): 3 sigma coverage >= 95 %
calm, >= 90 % turbulent with the filter-error method; three 40 s IMU + GPS drops at 100 Hz
with mu11, mu33, Cmq and every nuisance free: truth within 3 sigma, wall <= 60 s calm,
<= 180 s with the filter-error method on turbulent drops (``--target``, seed sets
``--target-seeds``).

``--diagnose`` also minimises each drop's cost from the truth (its physical values, initial
state, wind and biases): a miss whose fit from the truth ends lower than the estimate is a
local minimum, one whose estimate is as low or lower has a sigma that is too small.
``--quick``: 6 drops of 15 s at 50 Hz; ``--t1``, ``--rate``, ``--drops``, ``--seed0``,
``--methods`` narrow a run.

Each fit runs in a subprocess of its own, killed after ``--fit-timeout`` seconds and run
once more if it did not finish (the second failure is counted as a failed fit). Long
turbulent runs used to stop for good inside one fit, every thread asleep: jaxlib's batched
LAPACK solves waiting for their pieces inside XLA's intra-op thread pool, which the fit's
information pass no longer calls (:func:`fit.kalman.small_spd_inverse`); the subprocess
stays as a bound on any stop left. The subprocesses share one persistent compilation cache,
so each compiles nothing the first one compiled, and run with XLA's multi-threaded Eigen
off. ``--in-process`` fits in the benchmark's own process instead.

Each fit prints its wall and CPU seconds (on the shared 2-core machine the CPU seconds are
the comparable number); a filter-error fit also its Fisher sigma beside the reported one
(per parameter the larger of the Fisher and the sandwich sigma,
``FilterErrorOptions(covariance="larger")``) and its iterations, and the coverage table adds
the coverage of each of the two sigmas alone.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from _common import enable_x64, main

TRUTH = {"mu11": 0.31, "mu33": 0.47, "Cmq": -0.10}
NOMINAL = {"mu11": 0.2, "mu33": 0.4, "Cmq": -0.08}
SIGNALS = ("gyro", "accel", "pos_ned", "vel_ned")


def _truth_config(aero_error: bool):
    from paradyn_jax.presets import AERO_PRESETS, PRESET_ALPHA_DEG, personnel_config

    cfg = personnel_config("flat_circular", **TRUTH)
    if aero_error:
        table = AERO_PRESETS["flat_circular"]
        cfg["canopy"]["aero"] = {"alpha_deg": list(PRESET_ALPHA_DEG),
                                 "CT": [0.97 * v for v in table["CT"]],
                                 "CN": [1.05 * v for v in table["CN"]]}
    return cfg


def _drop(seed: int, *, t1: float, rate: float, turbulence: float, aero_error: bool,
          turbulence_modes: int = 8):
    import numpy as np

    import fit

    rng = np.random.default_rng(1000 + seed)
    return fit.synthesize(
        _truth_config(aero_error), t1=t1, rate=rate, gps_rate=5.0, signals=SIGNALS,
        theta0_deg=float(rng.uniform(20.0, 40.0)), phi0_deg=float(rng.uniform(-15.0, 15.0)),
        wind_ned=tuple(rng.uniform(-3.0, 3.0, 2)) + (0.0,), turbulence=turbulence,
        turbulence_modes=turbulence_modes,
        include_initial_state=False, nominal=NOMINAL, seed=seed)


def _fit(drops, free, options):
    import fit
    t, c = time.perf_counter(), time.process_time()
    res = fit.identify(drops, free, options=options)
    res.cpu_seconds = time.process_time() - c
    return res, time.perf_counter() - t


def _truth_start(drops, free, options) -> dict:
    """The diagnosis of a fit: the same cost minimised from the truth (physical values,
    initial state, wind and biases of ``/truth``). Output error: Levenberg-Marquardt on the
    whole record; filter error: Fisher scoring with the process noise at its first guess.
    Returns ``{"cost_at_truth", "cost", "values", "std"}`` (chi2 for output error, NLL for
    filter error): where ``cost`` is below the estimate's, the fit stopped in a local
    minimum; where the estimate's is lower (or equal) and the truth is outside 3 sigma, the
    sigma is wrong."""
    import numpy as np

    from fit.optimizers import Objective, levenberg_marquardt
    from fit.parameters import (ACCEL_BIAS, GYRO_BIAS, NUISANCE_SIZE, POS, RATES, VEL, WIND,
                                physical_to_internal)
    from fit.problem import Problem
    from fit.progress import FitProgress
    from fit.statistics import parameter_statistics
    if options.process_noise:
        from fit.filter_error import (FilterErrorOptions, FilterErrorProblem, _covariance,
                                      fisher_scoring)
        fe = options.filter_error or FilterErrorOptions()
        pr = FilterErrorProblem(drops, free, wind=options.wind, options=fe)
        x = pr.x0.copy()
        x[:pr.n_phys] = physical_to_internal(pr.drops[0].prepared.system, pr.specs, TRUTH)
        for d, drop in zip(pr.drops, drops):
            b = d.layout.blocks()
            blocks = [("wind", "wind_ned")] if d.layout.wind else []
            blocks += [(f"{n}_bias", f"{n}_bias") for n in d.layout.biased]
            for block, key in blocks:
                x[d.columns[b[block]]] = drop.truth[key]
        at_truth = pr.value(x)
        fe_x, state, _, _ = fisher_scoring(pr, x, iterations=fe.iterations, tol=fe.tol,
                                           fisher_every=fe.fisher_every)
        C_fisher, _, C_robust = _covariance(pr, fe_x, state[1], state[2], state[4])
        C = {"fisher": C_fisher, "robust": C_robust}.get(fe.covariance)
        if C is None:
            factor = np.sqrt(np.maximum(np.diag(C_robust) / np.diag(C_fisher), 1.0))
            C = C_fisher * np.outer(factor, factor)
        D = pr.physical_jacobian(fe_x)
        std = np.sqrt(np.abs(np.diag(D @ C[:pr.n_phys, :pr.n_phys] @ D.T)))
        return {"cost_at_truth": float(at_truth), "cost": float(state[0]),
                "values": pr.physical(fe_x), "std": dict(zip(free, std.tolist()))}
    pr = Problem(drops, free, wind=options.wind, gyro_bias=options.gyro_bias,
                 accel_bias=options.accel_bias, config=options.solver_config)
    for k, d in enumerate(drops):
        y0 = np.asarray(d.truth["initial_state"], dtype=np.float64)
        eta = np.zeros(NUISANCE_SIZE)
        eta[RATES], eta[VEL], eta[POS] = y0[3:6], y0[0:3], y0[10:13]
        eta[WIND] = d.truth["wind_ned"]
        eta[GYRO_BIAS], eta[ACCEL_BIAS] = d.truth["gyro_bias"], d.truth["accel_bias"]
        pr.restart(k, eta, y0[6:10])
    obj = Objective(pr)
    x = pr.x_from(TRUTH)
    at_truth = float(obj(x)["chi2"])
    x, _, _ = levenberg_marquardt(obj, x, max_iter=options.lm_iterations, tol=options.tol,
                                  progress=FitProgress(False), stage="from the truth")
    st = parameter_statistics(pr, x, obj(x))
    return {"cost_at_truth": at_truth, "cost": float(st["chi2"]), "values": st["values"],
            "std": dict(zip(free, (float(s) for s in st["std"])))}


def _whiteness_summary(res) -> dict:
    """The normalised innovations of a filter-error fit over its drops and channels: the
    median and largest absolute lag-1 autocorrelation, the median Ljung-Box(10) statistic
    (10 when white) and the range of their standard deviations (1 when the filter's
    covariances are right)."""
    import numpy as np

    ch = [v for w in res.whiteness for k, v in w.items() if k != "lags"]
    lag1 = np.array([abs(v["lag1"]) for v in ch])
    return {"lag1_median": float(np.median(lag1)), "lag1_max": float(np.max(lag1)),
            "ljung_box_median": float(np.median([v["ljung_box"] for v in ch])),
            "std_min": float(min(v["std"] for v in ch)),
            "std_max": float(max(v["std"] for v in ch))}


def _std_windows(res, free, drops, options, windows) -> dict:
    """Other sigmas of a filter-error fit, from one more information pass at the estimate:
    window -> name -> sigma. A window in seconds (or ``"auto"``: :func:`fit.kalman.andrews_lags`)
    is the reported sigma (``covariance="larger"``) with the sandwich's Bartlett window
    there and no innovation sandwich; ``"innovations:W"`` the reported sigma with the
    fit's own sandwich window and the innovation sandwich's over ``W`` s
    (``FilterErrorOptions.innovation_lag``, :meth:`fit.filter_error.FilterErrorProblem.
    innovation_covariance`)."""
    import numpy as np
    import jax.numpy as jnp

    from fit.filter_error import (FilterErrorOptions, FilterErrorProblem, _covariance,
                                  _information_of, drop_jacobians, reported_covariance,
                                  score_window)
    from fit.kalman import score_covariance
    fe = options.filter_error or FilterErrorOptions()
    pr = FilterErrorProblem(drops, free, wind=options.wind, options=fe)
    x = np.asarray(res.x)
    _, g, F, _, G_fit = pr.information(x)
    D = pr.physical_jacobian(x)
    P = pr.n_phys
    scores = None
    out = {}
    for w in windows:
        if str(w).startswith("innovations:"):
            G_inn = pr.innovation_covariance(x, F, float(str(w).split(":", 1)[1]))
            C_f, _, C_r = _covariance(pr, x, g, F, G_fit)
            C = reported_covariance("larger", C_f, C_r, _covariance(pr, x, g, F, G_inn)[2])
        else:
            if scores is None:      # each drop's per-sample scores, once
                scores = []
                for k, d in enumerate(pr.drops):
                    o, J_nu, J_S = drop_jacobians(d.layout, jnp.asarray(pr.local(x, k)),
                                                  d.data, d.prepared.system)
                    sk = np.asarray(_information_of(J_nu, J_S, o.innovations, o.S,
                                                    o.mask)[2])
                    scores.append((d.columns, sk, d.time))
            G = np.zeros_like(F)
            for c, sk, times in scores:
                lag = w if w == "auto" else float(w)
                G[np.ix_(c, c)] += score_covariance(sk, score_window(lag, sk, times, P))
            C_f, _, C_r = _covariance(pr, x, g, F, G)
            C = reported_covariance("larger", C_f, C_r)
        std = np.sqrt(np.abs(np.diag(D @ C[:P, :P] @ D.T)))
        out[str(w)] = dict(zip(free, std.tolist()))
    return out


def _row(res, sec, free, drops, options, diagnose: bool, windows=()) -> dict:
    cost = float(res.nll) if options.process_noise else float(res.cost)
    row = {"values": dict(res.values), "std": dict(res.std), "seconds": sec,
           "ok": all(res.std[k] == res.std[k] for k in free), "chi2_per_n": res.chi2_per_n,
           "cost": cost, "converged": bool(res.converged),
           "z": {k: (res.values[k] - TRUTH[k]) / res.std[k] if res.std[k] > 0 else float("nan")
                 for k in free}}
    row["within_3sigma"] = bool(row["ok"] and all(abs(row["z"][k]) <= 3 for k in free))
    # What the fit itself calls poorly determined (a combination with a relative sigma above
    # WEAK_REL_STD, such as mu11 and mu33 climbing together): inside its sigma, no estimate.
    from fit.statistics import WEAK_REL_STD
    row["determined"] = bool(res.identifiable and res.weak_rel_std <= WEAK_REL_STD)
    row["cpu_seconds"] = getattr(res, "cpu_seconds", float("nan"))
    row["compile_seconds"] = float(getattr(res, "compile_seconds", float("nan")) or 0.0)
    if getattr(res, "std_fisher", None):    # the filter-error method: both covariances
        row["std_fisher"], row["std_robust"] = dict(res.std_fisher), dict(res.std_robust)
        if getattr(res, "std_innovation", None):
            row["std_innovation"] = dict(res.std_innovation)
        row["covariance_method"] = res.covariance_method
        row["iterations"] = res.stages[0]["iterations"]
        row["evaluations"] = res.evaluations
        row["whiteness"] = _whiteness_summary(res)
        if windows:
            row["std_windows"] = _std_windows(res, free, drops, options, windows)
    if diagnose:
        t = _truth_start(drops, free, options)
        row["from_truth"] = t
        if row["within_3sigma"]:
            row["diagnosis"] = "covers"
        elif t["cost"] < cost - 0.5:
            row["diagnosis"] = "local minimum"
        else:
            row["diagnosis"] = "sigma too small"
    return row


def _print_row(label: str, row: dict, free) -> None:
    if row.get("failed"):
        print(f"  {label}: failed ({row['failed']})", flush=True)
        return
    text = f"  {label}: " + ", ".join(
        f"{k} {row['values'][k]:.4f} +- {row['std'][k]:.2g} ({row['z'][k]:+.1f})" for k in free)
    text += f"; cost {row['cost']:.1f} ({row['seconds']:.0f} s, cpu {row['cpu_seconds']:.0f} s)"
    if "std_fisher" in row:
        text += "; Fisher sigma " + ", ".join(
            f"{k} {row['std_fisher'][k]:.2g} ({(row['values'][k] - TRUTH[k]) / row['std_fisher'][k]:+.1f})"
            for k in free) + f"; {row['iterations']} iterations"
    if "whiteness" in row:
        w = row["whiteness"]
        text += (f"; innovations |lag-1| median {w['lag1_median']:.3f} max {w['lag1_max']:.3f},"
                 f" std {w['std_min']:.2f}-{w['std_max']:.2f}")
    for win, std in row.get("std_windows", {}).items():
        text += f"; window {win}: " + ", ".join(
            f"{(row['values'][k] - TRUTH[k]) / std[k]:+.1f}" for k in free)
    if "from_truth" in row:
        t = row["from_truth"]
        text += (f"; from the truth: cost {t['cost']:.1f} (at the truth {t['cost_at_truth']:.1f})"
                 f" -> {row['diagnosis']}")
    print(text, flush=True)


def _coverage(rows, free) -> dict:
    import numpy as np

    out = {}
    for k in (2, 3):
        inside = [all(abs(r["values"][n] - TRUTH[n]) <= k * r["std"][n] for n in free)
                  for r in rows if r["ok"]]
        per = {n: float(np.mean([abs(r["values"][n] - TRUTH[n]) <= k * r["std"][n]
                                 for r in rows if r["ok"]])) if rows else float("nan")
               for n in free}
        # Failed fits (NaN sigma) count as misses of the coverage.
        out[f"within_{k}sigma"] = {"all": float(np.sum(inside) / len(rows)) if rows
                                   else float("nan"), **per}
    if rows and all("determined" in r for r in rows):
        # Coverage that counts an estimate the fit itself calls undetermined as a miss.
        out["within_3sigma_determined"] = float(np.mean(
            [r["ok"] and r["determined"] and all(abs(r["values"][n] - TRUTH[n])
                                                 <= 3 * r["std"][n] for n in free)
             for r in rows]))
        out["undetermined"] = sum(not r["determined"] for r in rows)
    for key in ("std_fisher", "std_robust", "std_innovation"):
        if rows and all(key in r for r in rows):
            out[f"within_3sigma_{key[4:]}"] = float(np.mean(
                [r["ok"] and all(abs(r["values"][n] - TRUTH[n]) <= 3 * r[key][n] for n in free)
                 for r in rows]))
            out[f"within_2sigma_{key[4:]}"] = float(np.mean(
                [r["ok"] and all(abs(r["values"][n] - TRUTH[n]) <= 2 * r[key][n] for n in free)
                 for r in rows]))
    windows = sorted({w for r in rows for w in r.get("std_windows", {})})
    for w in windows:
        if all(w in r.get("std_windows", {}) for r in rows):
            for k in (2, 3):
                out.setdefault("within_sigma_window", {}).setdefault(w, {})[k] = float(
                    np.mean([r["ok"] and all(abs(r["values"][n] - TRUTH[n])
                                             <= k * r["std_windows"][w][n] for n in free)
                             for r in rows]))
    if rows and all("whiteness" in r for r in rows):
        out["whiteness"] = {key: float(np.median([r["whiteness"][key] for r in rows]))
                            for key in rows[0]["whiteness"]}
    out["fits"] = len(rows)
    out["failed"] = sum(not r["ok"] for r in rows)
    out["median_seconds"] = float(np.median([r["seconds"] for r in rows])) if rows else None
    out["diagnosis"] = {d: sum(r.get("diagnosis") == d for r in rows)
                        for d in ("covers", "local minimum", "sigma too small")}
    out["rows"] = rows
    return out


def _options(args):
    """The fit options of each method: ``{"output-error": ..., "filter-error": ...}``."""
    import fit
    from fit.filter_error import FilterErrorOptions

    base = fit.FitOptions(wind=True)
    fe = {}
    if args.noise_model:
        fe["noise_model"] = args.noise_model
    if args.score_lag is not None:
        fe["score_lag"] = args.score_lag if args.score_lag >= 0 else "auto"
    if args.innovation_lag is not None:
        fe["innovation_lag"] = args.innovation_lag if args.innovation_lag >= 0 else None
    if args.filter_step is not None:
        fe["filter_step"] = args.filter_step if args.filter_step > 0 else None
    return {"output-error": base,
            "filter-error": base.replace(process_noise=True,
                                         filter_error=FilterErrorOptions(**fe) if fe
                                         else None)}


def _plain(obj):
    """``obj`` with NumPy numbers and arrays as Python ones (NaN kept: JSON between this
    script and its subprocesses)."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _fit_spec(spec: dict, args) -> dict:
    """One fit of the coverage or the target: ``spec`` = ``{"seeds", "t1", "rate",
    "turbulence", "aero", "method"}``; returns its row (:func:`_row`)."""
    free = list(TRUTH)
    opts = _options(args)[spec["method"]]
    drops = [_drop(s, t1=spec["t1"], rate=spec["rate"], turbulence=spec["turbulence"],
                   aero_error=spec["aero"], turbulence_modes=args.turbulence_modes)
             for s in spec["seeds"]]
    res, sec = _fit(drops, free, opts)
    windows = [w.strip() for w in (args.windows or "").split(",") if w.strip()]
    return _row(res, sec, free, drops, opts, args.diagnose, windows)


def _failed_row(spec: dict, why: str) -> dict:
    nan = float("nan")
    return {"values": {k: nan for k in TRUTH}, "std": {k: nan for k in TRUTH},
            "z": {k: nan for k in TRUTH}, "seconds": nan, "cpu_seconds": nan,
            "ok": False, "within_3sigma": False, "chi2_per_n": nan, "cost": nan,
            "converged": False, "compile_seconds": nan, "failed": why}


def _isolated(spec: dict, args, cache: str) -> dict:
    """:func:`_fit_spec` in a subprocess of this script (``--fit-one``), killed after
    ``args.fit_timeout`` seconds and tried once more; a failed row after two failures."""
    cmd = [sys.executable, os.path.abspath(__file__), "--fit-one", json.dumps(spec),
           "--turbulence", str(args.turbulence),
           "--turbulence-modes", str(args.turbulence_modes)]
    if args.diagnose:
        cmd.append("--diagnose")
    if args.noise_model:
        cmd += ["--noise-model", args.noise_model]
    if args.score_lag is not None:
        cmd += ["--score-lag", str(args.score_lag)]
    if args.innovation_lag is not None:
        cmd += ["--innovation-lag", str(args.innovation_lag)]
    if args.windows:
        cmd += ["--windows", args.windows]
    if args.filter_step is not None:
        cmd += ["--filter-step", str(args.filter_step)]
    # Eigen's intra-op threads off: the filter's matrices (at most 25 x 25) gain nothing from
    # them (it did not prevent the all-asleep stops, whose cause was the batched LAPACK
    # solves, fit.kalman.small_spd_inverse).
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache, XLA_FLAGS=flags)
    why = ""
    for attempt in (1, 2):
        with tempfile.NamedTemporaryFile("r", suffix=".json") as out:
            try:
                proc = subprocess.run(cmd + ["--row-out", out.name], env=env,
                                      timeout=args.fit_timeout * len(spec["seeds"]),
                                      capture_output=True, text=True)
                text = out.read()
                if proc.returncode == 0 and text:
                    row = json.loads(text)
                    row["attempts"] = attempt
                    return row
                why = f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}"
            except subprocess.TimeoutExpired:
                why = f"timed out after {args.fit_timeout * len(spec['seeds']):.0f} s"
        print(f"    seeds {spec['seeds']} attempt {attempt}: {why}", flush=True)
    return _failed_row(spec, why)


def _fit_one_main(argv) -> int:
    """The subprocess of :func:`_isolated`: one fit, its row written as JSON."""
    import argparse
    p = argparse.ArgumentParser()
    _arguments(p)
    p.add_argument("--fit-one", required=True)
    p.add_argument("--row-out", required=True)
    args = p.parse_args(argv)
    jax = enable_x64()
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    row = _fit_spec(json.loads(args.fit_one), args)
    with open(args.row_out, "w") as f:
        json.dump(_plain(row), f)
    return 0


def run(args) -> dict:
    enable_x64()
    import jax
    jax.config.update("jax_cpu_enable_async_dispatch", False)   # one program at a time

    n = args.drops or (6 if args.quick else 20)
    t1 = args.t1 or (15.0 if args.quick else 40.0)
    rate = args.rate or (50.0 if args.quick else 100.0)
    free = list(TRUTH)
    conditions = {"calm": (0.0, False, ["output-error"]),
                  "turbulent": (args.turbulence, False, ["output-error", "filter-error"]),
                  "aero": (0.0, True, ["output-error"])}
    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR") or tempfile.mkdtemp(
        prefix="bench-coverage-xla-")

    def one(spec):
        if args.in_process:
            return _fit_spec(spec, args)
        return _isolated(spec, args, cache)
    methods_wanted = args.methods.split(",") if args.methods else None
    result = {"drops": n, "t1": t1, "rate": rate, "truth": TRUTH, "conditions": {},
              "seed0": args.seed0}
    for cond, (turb, aero, methods) in conditions.items():
        if args.only and cond not in args.only.split(","):
            continue
        seeds = range(args.seed0, args.seed0 + n)
        for name in methods:
            if methods_wanted and name not in methods_wanted:
                continue
            rows = []
            for s in seeds:
                row = one({"seeds": [s], "t1": t1, "rate": rate, "turbulence": turb,
                           "aero": aero, "method": name})
                row["seed"] = s
                rows.append(row)
                if args.rows_log:
                    with open(args.rows_log, "a") as f:
                        f.write(json.dumps(_plain({"condition": cond, "method": name, **row}))
                                + "\n")
                _print_row(f"{cond} {name} seed {s}", row, free)
            result["conditions"][f"{cond} / {name}"] = _coverage(rows, free)
    if args.target:
        result["target"] = []
        sets = [[int(v) for v in s.split(",")] for s in args.target_seeds.split(";")]
        for turb, name, method in ((0.0, "calm", "output-error"),
                                   (args.turbulence, "turbulent / filter-error",
                                    "filter-error")):
            if name not in args.target_conditions.split(";") and \
                    name.split(" ")[0] not in args.target_conditions.split(";"):
                continue
            for seeds in sets:
                row = one({"seeds": seeds, "t1": 40.0, "rate": 100.0, "turbulence": turb,
                           "aero": False, "method": method})
                row.update(seeds=seeds, condition=name)
                result["target"].append(row)
                _print_row(f"target {name} seeds {seeds}", row, free)
    return result


def report(r: dict) -> str:
    lines = [f"coverage over {r['drops']} drops per condition (seeds {r['seed0']}..; "
             f"{r['t1']:g} s, {r['rate']:g} Hz IMU, 5 Hz GPS, no attitude, no initial "
             f"state, unknown wind; free {', '.join(r['truth'])})",
             f"{'condition / method':32s} {'2 sigma':>8s} {'3 sigma':>8s} {'failed':>7s} "
             f"{'median s':>9s}  diagnosis of the misses"]
    for name, c in r["conditions"].items():
        diag = c["diagnosis"]
        lines.append(f"{name:32s} {c['within_2sigma']['all']:8.2f} "
                     f"{c['within_3sigma']['all']:8.2f} {c['failed']:7d} "
                     f"{c['median_seconds']:9.1f}  local minimum {diag['local minimum']}, "
                     f"sigma too small {diag['sigma too small']}")
        for w, cov in c.get("within_sigma_window", {}).items():
            label = (f"  innovation sandwich {w.split(':', 1)[1]} s" if w.startswith("innovations:")
                     else "  sandwich window " + w + (" s" if w != "auto" else ""))
            lines.append(f"{label:32s} "
                         f"{cov[2]:8.2f} {cov[3]:8.2f}")
        if "whiteness" in c:
            wh = c["whiteness"]
            lines.append(f"  innovations (median over drops): |lag-1| median "
                         f"{wh['lag1_median']:.3f}, max {wh['lag1_max']:.3f}; Ljung-Box(10) "
                         f"median {wh['ljung_box_median']:.1f}; std {wh['std_min']:.2f}-"
                         f"{wh['std_max']:.2f}")
        if "within_3sigma_determined" in c:
            lines.append(f"{'  determined estimates only':32s} {'':8s} "
                         f"{c['within_3sigma_determined']:8.2f}  ({c['undetermined']} fits "
                         f"warn 'poorly determined', counted as misses)")
        for key in ("fisher", "robust", "innovation"):
            if f"within_3sigma_{key}" in c:
                lines.append(f"{'  with the ' + key + ' sigma':32s} "
                             f"{c[f'within_2sigma_{key}']:8.2f} {c[f'within_3sigma_{key}']:8.2f}")
    for t in r.get("target", []):
        limit = 60 if t["condition"] == "calm" else 180
        lines.append(f"target {t['condition']}, three 40 s IMU + GPS drops (seeds "
                     f"{t['seeds']}): " + ", ".join(
                         f"{k} {t['values'][k]:.4f} +- {t['std'][k]:.2g} ({t['z'][k]:+.1f})"
                         for k in r["truth"])
                     + f"; within 3 sigma: {t['within_3sigma']}; {t['seconds']:.0f} s "
                     f"(target <= {limit} s)")
    lines.append("targets: 3 sigma coverage >= 0.95 calm, >= 0.90 turbulent (filter-error)")
    return "\n".join(lines)


def _arguments(p):
    p.add_argument("--drops", type=int, default=None,
                   help="drops per condition (default 20, 6 with --quick)")
    p.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--t1", type=float, default=None,
                   help="record length, s (default 40, 15 with --quick)")
    p.add_argument("--rate", type=float, default=None,
                   help="IMU rate, Hz (default 100, 50 with --quick)")
    p.add_argument("--turbulence", type=float, default=0.02,
                   help="turbulence level of the turbulent condition (default 0.02)")
    p.add_argument("--turbulence-modes", type=int, default=8,
                   help="sinusoids per gust component (fit.synthesize turbulence_modes, "
                        "default 8)")
    p.add_argument("--only", default=None, help="conditions to run: calm,turbulent,aero")
    p.add_argument("--methods", default=None,
                   help="methods to run: output-error,filter-error (default both)")
    p.add_argument("--diagnose", action="store_true",
                   help="also fit from the truth: local minimum or wrong sigma, per miss")
    p.add_argument("--target", action="store_true",
                   help="also the three-drop 40 s target fits")
    p.add_argument("--target-seeds", default="10,11,12;30,31,32;50,51,52",
                   help="seed sets of the target fits, ';' between sets")
    p.add_argument("--target-conditions", default="calm;turbulent",
                   help="target conditions: calm;turbulent (default both)")
    p.add_argument("--noise-model", default=None,
                   help="the filter-error method's noise model (FilterErrorOptions "
                        "noise_model; default the fit's)")
    p.add_argument("--score-lag", type=float, default=None,
                   help="the sandwich covariance's Bartlett window, s; -1: chosen from the "
                        "scores (FilterErrorOptions score_lag 'auto'); default the fit's")
    p.add_argument("--innovation-lag", type=float, default=None,
                   help="the innovation sandwich's window, s; -1: none (FilterErrorOptions "
                        "innovation_lag None); default the fit's")
    p.add_argument("--filter-step", type=float, default=None,
                   help="the filter-error method's step where only the inertial unit records, "
                        "s (FilterErrorOptions filter_step; 0: every sample; default the "
                        "fit's)")
    p.add_argument("--windows", default=None,
                   help="also the filter-error sigma with the sandwich's Bartlett window at "
                        "each of these (seconds or 'auto', comma-separated), from one more "
                        "information pass per fit; 'innovations:W': the larger of the fit's "
                        "sigma and the sandwich from the innovations' autocorrelation over "
                        "W seconds")
    p.add_argument("--fit-timeout", type=float, default=1200.0,
                   help="seconds per drop before a fit's subprocess is killed and run once "
                        "more (default 1200)")
    p.add_argument("--rows-log", default=None,
                   help="append each coverage fit's row to this file as it ends (JSON lines)")
    p.add_argument("--in-process", action="store_true",
                   help="fit in this process, not one subprocess per fit")


if __name__ == "__main__":
    if "--fit-one" in sys.argv:
        sys.exit(_fit_one_main(sys.argv[1:]))
    sys.exit(main("coverage", __doc__, run, report, arguments=_arguments))
