"""Benchmark: does the drop that ``fit.design`` recommends shrink the uncertainty more than a
plain 30 deg pitch release?

1. A first, weakly informative drop (a 10 deg release, 12 s, attitude and rates) is fitted:
   that estimate and its covariance are "what we know now".
2. ``fit.design`` ranks candidate drops (release pitch 10-60 deg, roll 0 or 20 deg, release
   rates, 20 s) by the expected D-optimal shrink.
3. The recommended drop and a plain 30 deg pitch release are synthesised (noise, the same
   truth and seed), and each is fitted together with the first drop. The report gives the
   standard deviations each joint fit reports, the ratio of their covariance determinants,
   and whether the truth lies within 3 sigma of both.
"""

from __future__ import annotations

import math
import sys
import time

from _common import enable_x64, main

TRUTH = {"mu11": 0.25, "mu33": 0.5}
NOMINAL = {"mu11": 0.2, "mu33": 0.4}
FREE = ["mu11", "mu33"]


def run(args) -> dict:
    enable_x64()
    import numpy as np

    import fit
    from fit.design import Candidate, candidate_grid, design
    from paradyn_jax.presets import personnel_config

    truth = personnel_config("flat_circular", Cmq=-0.08, **TRUTH)
    t1 = 12.0 if args.quick else 20.0
    first = fit.synthesize(truth, t1=12.0, rate=50.0, theta0_deg=10.0, seed=1,
                           signals=("theta", "phi", "psi", "p", "q", "r"),
                           include_initial_state=False, nominal=NOMINAL)
    t = time.perf_counter()
    now = fit.identify([first], FREE)
    t_first = time.perf_counter() - t
    estimate = dict(now.values)
    cov = np.asarray(now.covariance)
    rates = [(0.0, 0.0, 0.0)] if args.quick else [(0.0, 0.0, 0.0), (0.0, 0.3, 0.0)]
    cands = candidate_grid(theta0_deg=(10.0, 30.0, 60.0) if args.quick
                           else (10.0, 20.0, 30.0, 45.0, 60.0),
                           phi0_deg=(0.0,) if args.quick else (0.0, 20.0), omega_B=rates,
                           t1=t1, rate=50.0)
    plain = Candidate(30.0, 0.0, (0.0, 0.0, 0.0), t1, 50.0)
    if plain not in cands:
        cands.append(plain)
    t = time.perf_counter()
    ranking = design(personnel_config("flat_circular", Cmq=-0.08, **NOMINAL), estimate,
                     covariance=cov, candidates=cands)
    t_design = time.perf_counter() - t
    best = ranking.best["candidate"]
    expected = {r["label"]: r for r in ranking.ranked}

    def joint(c: Candidate) -> dict:
        drop = fit.synthesize(truth, t1=c.t1, rate=c.rate, theta0_deg=c.theta0_deg,
                              phi0_deg=c.phi0_deg, omega_B=c.omega_B, signals=c.signals,
                              seed=2, include_initial_state=False, nominal=NOMINAL)
        res = fit.identify([first, drop], FREE)
        C = np.asarray(res.covariance)
        within = all(abs(res.values[n] - TRUTH[n]) <= 3 * res.std[n] for n in FREE)
        return {"label": c.label(), "values": res.values, "std": res.std,
                "log_det": float(np.linalg.slogdet(C)[1]), "truth_within_3sigma": within,
                "expected_std": expected[c.label()]["std"]}

    rec, base = joint(best), joint(plain)
    return {"first": {"values": now.values, "std": now.std, "seconds": t_first},
            "design_seconds": t_design, "candidates": len(cands),
            "recommended": rec, "plain_30deg": base,
            "det_ratio_recommended_over_plain": math.exp(rec["log_det"] - base["log_det"])}


def report(r: dict) -> str:
    def line(tag, d):
        stds = ", ".join(f"{n} {d['values'][n]:.4f} +- {d['std'][n]:.2g} (expected "
                         f"{d['expected_std'][n]:.2g})" for n in FREE)
        return (f"{tag:12s} {d['label']}\n{'':12s} {stds}; truth within 3 sigma: "
                f"{d['truth_within_3sigma']}")

    first = ", ".join(f"{n} {r['first']['values'][n]:.4f} +- {r['first']['std'][n]:.2g}"
                      for n in FREE)
    return "\n".join([
        f"now (a 10 deg, 12 s drop): {first}  (truth {TRUTH})",
        f"design: {r['candidates']} candidates in {r['design_seconds']:.1f} s",
        line("recommended", r["recommended"]), line("plain 30 deg", r["plain_30deg"]),
        f"det C(recommended + first) / det C(plain 30 deg + first) = "
        f"{r['det_ratio_recommended_over_plain']:.3g} (target < 1)"])


if __name__ == "__main__":
    sys.exit(main("design", __doc__, run, report))
