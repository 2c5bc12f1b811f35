"""Benchmark: a one-parameter branch of steady descents with its Hopf points, and one
periodic orbit by shooting (docs/stability-maps.md).

Targets (this 2-core machine): the branch of the benchmark parachute in ``mu33`` over
[0, 1] with its Hopf points located exactly <= 30 s; one planar periodic orbit (the cycle a
30 deg release settles on at ``mu33 = 0.6``: the settling simulation, then Newton on the
shooting equations with the monodromy) <= 10 s. The first call of each compiles its
programs and is reported apart; the timed runs are warm, the median of ``--repeats``.
Accuracy beside speed: ``|Re lambda|`` at the Hopf points, the shooting residual and the
distance of the trivial Floquet multiplier from 1.
"""

from __future__ import annotations

import sys

from _common import block, first_call, main, parachute, repeats, timed  # noqa: F401

NAME, LO, HI = "mu33", 0.0, 1.0
CYCLE_MU33 = 0.6


def run(args) -> dict:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import paradyn_jax as pj
    from paradyn_jax.stability.periodic import SHOOTING

    n = repeats(args, default=3, quick=1)
    system = parachute()

    def branch():
        return pj.hopf_points(system, NAME, LO, HI)

    first_branch, hopf = first_call(branch)
    branch_s, _, _ = timed(branch, repeats=n)
    cyc = pj.replace(system, mu33=CYCLE_MU33)

    def orbit():
        return pj.periodic_orbit(cyc, theta0_deg=30.0, planar=True, t_settle=120.0)

    first_orbit, o = first_call(orbit)
    orbit_s, _, _ = timed(orbit, repeats=n)
    return {
        "branch": {"first_call_s": first_branch, "median_s": branch_s, "target_s": 30.0,
                   "hopf_points": [{"value": h["value"], "omega_rad_s": h["omega_rad_s"],
                                    "mode": h["mode"], "plane": h["plane"],
                                    "abs_re_lambda": abs(h["eigenvalue"][0])} for h in hopf]},
        "orbit": {"first_call_s": first_orbit, "median_s": orbit_s, "target_s": 10.0,
                  "mu33": CYCLE_MU33, "period_s": o.period_s,
                  "amplitude_deg": o.amplitude_deg, "residual": o.residual,
                  "trivial_multiplier_error": float(np.min(np.abs(o.floquet_multipliers - 1))),
                  "stable": o.stable, "stable_3d": o.stable_3d,
                  "shooting_config": repr(SHOOTING)},
    }


def report(r: dict) -> str:
    b, o = r["branch"], r["orbit"]
    lines = [(f"branch of {NAME} in [{LO:g}, {HI:g}] with Hopf points: {b['median_s']:.2f} s "
             f"warm (target {b['target_s']:g} s; first call {b['first_call_s']:.1f} s)")]
    for h in b["hopf_points"]:
        lines.append(f"  Hopf {NAME} = {h['value']:.6f} ({h['mode']}, {h['plane']}), omega "
                     f"{h['omega_rad_s']:.4f} rad/s, |Re lambda| {h['abs_re_lambda']:.1e}")
    lines.append(f"periodic orbit at mu33 {o['mu33']:g}: {o['median_s']:.2f} s warm (target "
                 f"{o['target_s']:g} s; first call {o['first_call_s']:.1f} s): period "
                 f"{o['period_s']:.4f} s, amplitude {o['amplitude_deg']:.3f} deg, residual "
                 f"{o['residual']:.1e}, |mu_trivial - 1| {o['trivial_multiplier_error']:.1e}, "
                 f"stable in the plane {o['stable']}, in 3-D {o['stable_3d']}")
    return "\n".join(lines)


if __name__ == "__main__":
    from paradyn_jax.solver_config import TRAJECTORY
    from paradyn_jax.stability.periodic import SHOOTING

    sys.exit(main("bifurcation", __doc__, run, report,
                  configs={"shooting": SHOOTING, "settling": TRAJECTORY}))
