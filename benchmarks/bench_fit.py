"""Benchmark: identify mu11 and mu33 from the three synthetic drops of ``data/drops/``.

    python benchmarks/bench_fit.py [--guess mu11=0.05,mu33=0.9] [--json FILE] [--progress]

One joint fit of the shared ``mu11``, ``mu33`` with the initial state of every drop whose file
has none (``dropout_theta40_noinit.h5``) free, from the first guess ``--guess`` (default the far
guess ``mu11 = 0.05, mu33 = 0.9``; ``--guess nominal`` uses the files' configuration), then each
drop alone, with the fit's default solver configuration (``paradyn_jax.solver_config.FIT``:
Tsit5, rtol 1e-6, atol 1e-8). Wall times include compilation. Prints the estimates with their
standard deviations against the truth in the files' ``/truth`` (read here only, never by the
fitter) and the deviation in standard deviations; ``--json FILE`` writes the numbers.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from _common import HERE, config_record, enable_x64, header, machine, write_json

enable_x64()
from paradyn_jax.solver_config import FIT  # noqa: E402

DROPS = HERE.parent / "data" / "drops"


def _guess(text: str) -> dict | None:
    if text == "nominal":
        return None
    out = {}
    for item in text.split(","):
        name, _, value = item.partition("=")
        out[name.strip()] = float(value)
    return out


def _row(name, value, std, truth):
    dev = (value - truth) / std if std and math.isfinite(std) and std > 0 else float("nan")
    return (f"  {name:>5s} = {value:.5f} +- {std:.5f}   truth {truth:.5f}   "
            f"error {value - truth:+.5f} ({dev:+.2f} std)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--guess", default="mu11=0.05,mu33=0.9",
                        help="first guess NAME=VALUE,... or 'nominal' (default "
                             "mu11=0.05,mu33=0.9)")
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--progress", action="store_true", help="show the fit's progress")
    parser.add_argument("--no-single", action="store_true",
                        help="skip the single-drop fits")
    parser.add_argument("--drops", nargs="*", help="drop files (default data/drops/*.h5)")
    args = parser.parse_args(argv)

    from fit.droptest import read_droptest
    from fit.identify import identify

    paths = args.drops or sorted(str(p) for p in DROPS.glob("*.h5"))
    if not paths:
        print(f"bench_fit: no drop files in {DROPS}", file=sys.stderr)
        return 2
    drops = [read_droptest(p) for p in paths]
    truth = {k: float(drops[0].truth[k]) for k in ("mu11", "mu33")} if drops[0].truth else {}
    guess = _guess(args.guess)
    free = ["mu11", "mu33"]
    print(header("bench_fit", {"fit (identify's default)": FIT}))
    print(f"  {len(paths)} drops ({', '.join(os.path.basename(p) for p in paths)}), "
          f"free {', '.join(free)} + missing initial states, guess "
          f"{guess if guess else 'nominal'}")
    results = {"benchmark": "fit", "machine": machine(), "configs": {"fit": config_record(FIT)},
               "guess": guess, "truth": truth, "files": [os.path.basename(p) for p in paths]}

    t0, c0 = time.perf_counter(), time.process_time()
    res = identify(drops, free, guess=guess, progress=args.progress,
                   labels=[os.path.basename(p) for p in paths])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"joint fit: wall {wall:.1f} s, CPU {cpu:.1f} s (first compile "
          f"{res.compile_seconds:.1f} s wall), {res.evaluations} evaluations, "
          f"converged {res.converged}, chi2/n {res.chi2_per_n:.4f}, reduced chi2 "
          f"{res.reduced_chi2:.4f}, n {res.n}, fitted numbers {res.n_parameters}")
    for name in free:
        print(_row(name, res.values[name], res.std[name], truth.get(name, float("nan"))))
    print(f"  correlation(mu11, mu33) = {res.correlation[0, 1]:+.3f}, condition number "
          f"{res.condition_number:.3g}")
    for d in res.drops:
        print(f"  {d.label}: initial state {d.initial_from}; fit % " + ", ".join(
            f"{k} {v:.1f}" for k, v in d.fit_percent.items()))
    for w in res.warnings:
        print(f"  warning: {w}")
    results["joint"] = {"wall_s": wall, "cpu_s": cpu, **res.to_json()}
    results["joint"]["errors_in_std"] = {
        n: (res.values[n] - truth[n]) / res.std[n] for n in free if n in truth}

    if not args.no_single:
        results["single"] = []
        for p, drop in zip(paths, drops):
            t0 = time.perf_counter()
            r = identify([drop], free, guess=guess, labels=[os.path.basename(p)])
            w = time.perf_counter() - t0
            print(f"single {os.path.basename(p)}: wall {w:.1f} s, converged {r.converged}, "
                  f"reduced chi2 {r.reduced_chi2:.4f}")
            for name in free:
                print(_row(name, r.values[name], r.std[name], truth.get(name, float("nan"))))
            results["single"].append({"file": os.path.basename(p), "wall_s": w,
                                      "values": r.values, "std": r.std,
                                      "reduced_chi2": r.reduced_chi2,
                                      "converged": r.converged})
        better = all(res.std[n] < min(s["std"][n] for s in results["single"]) for n in free)
        print(f"joint standard deviations below every single drop's: {better}")
        results["joint_beats_single"] = better
    if args.json:
        write_json(args.json, results)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
