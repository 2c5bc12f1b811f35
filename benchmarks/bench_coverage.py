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
with mu11, mu33, Cmq and every nuisance free: truth within 3 sigma, wall <= 60 s calm
(``--target``).
"""

from __future__ import annotations

import sys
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


def _drop(seed: int, *, t1: float, rate: float, turbulence: float, aero_error: bool):
    import numpy as np

    import fit

    rng = np.random.default_rng(1000 + seed)
    return fit.synthesize(
        _truth_config(aero_error), t1=t1, rate=rate, gps_rate=5.0, signals=SIGNALS,
        theta0_deg=float(rng.uniform(20.0, 40.0)), phi0_deg=float(rng.uniform(-15.0, 15.0)),
        wind_ned=tuple(rng.uniform(-3.0, 3.0, 2)) + (0.0,), turbulence=turbulence,
        include_initial_state=False, nominal=NOMINAL, seed=seed)


def _fit(drops, free, options):
    import fit
    t = time.perf_counter()
    res = fit.identify(drops, free, options=options)
    return res, time.perf_counter() - t


def _coverage(rows, free) -> dict:
    import numpy as np

    out = {}
    for k in (2, 3):
        inside = [all(abs(r["values"][n] - TRUTH[n]) <= k * r["std"][n] for n in free)
                  for r in rows if r["ok"]]
        per = {n: float(np.mean([abs(r["values"][n] - TRUTH[n]) <= k * r["std"][n]
                                 for r in rows if r["ok"]])) if rows else float("nan")
               for n in free}
        out[f"within_{k}sigma"] = {"all": float(np.mean(inside)) if inside else float("nan"),
                                   **per}
    out["fits"] = len(rows)
    out["failed"] = sum(not r["ok"] for r in rows)
    out["median_seconds"] = float(np.median([r["seconds"] for r in rows])) if rows else None
    return out


def run(args) -> dict:
    enable_x64()
    import fit

    n = args.drops or (3 if args.quick else 20)
    t1 = 15.0 if args.quick else 40.0
    rate = 50.0 if args.quick else 100.0
    free = list(TRUTH)
    base = fit.FitOptions(wind=True)
    conditions = {"calm": (0.0, False, [("output-error", base)]),
                  "turbulent": (0.02, False, [("output-error", base)]),
                  "aero": (0.0, True, [("output-error", base)])}
    if "process_noise" in fit.FitOptions.__dataclass_fields__:
        conditions["turbulent"][2].append(("filter-error", base.replace(process_noise=True)))
    result = {"drops": n, "t1": t1, "rate": rate, "truth": TRUTH, "conditions": {}}
    for cond, (turb, aero, methods) in conditions.items():
        if args.only and cond not in args.only.split(","):
            continue
        drops = [_drop(s, t1=t1, rate=rate, turbulence=turb, aero_error=aero)
                 for s in range(n)]
        for name, opts in methods:
            rows = []
            for d in drops:
                res, sec = _fit([d], free, opts)
                rows.append({"values": res.values, "std": res.std, "seconds": sec,
                             "ok": all(res.std[k] == res.std[k] for k in free),
                             "chi2_per_n": res.chi2_per_n})
                print(f"  {cond} {name}: " + ", ".join(
                    f"{k} {res.values[k]:.4f} +- {res.std[k]:.2g}" for k in free)
                    + f" ({sec:.0f} s)", flush=True)
            result["conditions"][f"{cond} / {name}"] = _coverage(rows, free)
    if args.target:
        drops = [_drop(s, t1=40.0, rate=100.0, turbulence=0.0, aero_error=False)
                 for s in range(100, 103)]
        res, sec = _fit(drops, free, base)
        result["target"] = {"values": res.values, "std": res.std, "seconds": sec,
                            "within_3sigma": all(abs(res.values[k] - TRUTH[k])
                                                 <= 3 * res.std[k] for k in free)}
    return result


def report(r: dict) -> str:
    lines = [f"coverage over {r['drops']} drops per condition ({r['t1']:g} s, "
             f"{r['rate']:g} Hz IMU, 5 Hz GPS, no attitude, no initial state, unknown wind; "
             f"free {', '.join(r['truth'])})",
             f"{'condition / method':32s} {'2 sigma':>8s} {'3 sigma':>8s} {'failed':>7s} "
             f"{'median s':>9s}"]
    for name, c in r["conditions"].items():
        lines.append(f"{name:32s} {c['within_2sigma']['all']:8.2f} "
                     f"{c['within_3sigma']['all']:8.2f} {c['failed']:7d} "
                     f"{c['median_seconds']:9.1f}")
    if "target" in r:
        t = r["target"]
        lines.append("target, three 40 s IMU + GPS drops: " + ", ".join(
            f"{k} {t['values'][k]:.4f} +- {t['std'][k]:.2g}" for k in r["truth"])
            + f"; truth within 3 sigma: {t['within_3sigma']}; {t['seconds']:.0f} s "
            "(target <= 60 s)")
    lines.append("targets: 3 sigma coverage >= 0.95 calm, >= 0.90 turbulent (filter-error)")
    return "\n".join(lines)


def _arguments(p):
    p.add_argument("--drops", type=int, default=None,
                   help="drops per condition (default 20, 3 with --quick)")
    p.add_argument("--only", default=None, help="conditions to run: calm,turbulent,aero")
    p.add_argument("--target", action="store_true",
                   help="also the three-drop 40 s target fit")


if __name__ == "__main__":
    sys.exit(main("coverage", __doc__, run, report, arguments=_arguments))
