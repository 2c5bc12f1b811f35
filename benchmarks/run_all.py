"""Run every benchmark of this folder, each in its own process, collect their JSON results into
one file and print a summary table.

    python benchmarks/run_all.py [--quick] [--json benchmarks/results.json] [--only NAME ...]
    python benchmarks/run_all.py --from-json benchmarks/results.json --markdown

Each script runs alone in a fresh interpreter (``bench_sweep.py`` must set its host device count
before JAX starts). ``--quick`` passes ``--quick`` on for a short smoke run. The cluster and
fit benchmarks (``bench_cluster.py``, which needs the ``cluster`` extra, and ``bench_fit.py``,
which has no quick mode) run only when named: ``--only cluster fit``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import header, machine, table, write_json  # noqa: E402

BENCHMARKS = ("vector_field", "trajectory", "gradient", "sweep")
#: Run only when named with ``--only``.
OPTIONAL = ("cluster", "fit")


def run_one(name: str, quick: bool, extra=()) -> dict:
    script = HERE / f"bench_{name}.py"
    with tempfile.TemporaryDirectory(prefix="paradyn-bench-") as tmp:
        out = pathlib.Path(tmp) / f"{name}.json"
        cmd = [sys.executable, str(script), "--json", str(out), *extra]
        if quick and name != "fit":
            cmd.append("--quick")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        sys.stdout.write(proc.stdout)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-4000:])
            return {"benchmark": name, "error": f"exit code {proc.returncode}",
                    "stderr_tail": proc.stderr[-2000:], "wall_s": wall}
        result = json.loads(out.read_text()) if out.exists() else {"benchmark": name}
        result["wall_s"] = wall
        return result


def summary_rows(results: dict):
    """(benchmark, measurement, value, comparator, accuracy) rows of the headline numbers."""
    rows = []
    r = results.get("vector_field")
    if r and "error" not in r:
        rows.append(("vector_field", "jit one call (system as argument)",
                     f"{r['jax_one_call_s'] * 1e6:.1f} us",
                     f"numba {r['numba_one_call_s'] * 1e6:.1f} us",
                     f"max rel diff {r['max_rel_diff_numba_vs_jax']:.0e}"))
        rows.append(("vector_field", "jit one call (system closed over)",
                     f"{r['jax_one_call_closed_s'] * 1e6:.1f} us", "", ""))
        rows.append(("vector_field", f"jit(vmap) {r['batch']} states",
                     f"{r['jax_batched_ns_per_state']:.0f} ns/state",
                     f"numba {r['numba_batched_ns_per_state']:.0f} ns/state", ""))
    r = results.get("trajectory")
    if r and "error" not in r:
        for name, m in r["methods"].items():
            rows.append(("trajectory", name, f"{m['run_s'] * 1e3:.2f} ms",
                         f"{m['time_vs_tsit5']:.2f} x tsit5",
                         f"final max|err| {m['max_abs_err']:.1e}, theta {m['theta_err_deg']:.1e} deg"))
    r = results.get("gradient")
    if r and "error" not in r:
        rows.append(("gradient", "forward loss (diffeqsolve)", f"{r['forward_s'] * 1e3:.1f} ms",
                     "", ""))
        rows.append(("gradient", "forward loss (this package's loop)",
                     f"{r['own_forward_s'] * 1e3:.1f} ms", "", ""))
        for name, v in r["variants"].items():
            rows.append(("gradient", name, f"{v['run_s'] * 1e3:.1f} ms",
                         f"{v['ratio_to_forward']:.2f} x forward, "
                         f"{v['ratio_to_own_forward']:.2f} x own loop (target < 4)",
                         f"err vs FD {v['rel_err_vs_fd']:.1e}"))
    r = results.get("sweep")
    if r and "error" not in r:
        for name, m in r["methods"].items():
            a = r["accuracy"][name]
            rows.append(("sweep", f"{name} ({m['cases']} cases)",
                         f"{m['cases_per_s']:.1f} cases/s", "",
                         f"max|dxi| {a['damping_ratio_max_abs_diff']:.1e}, "
                         f"max|dT| {a['period_s_max_abs_diff']:.1e} s, "
                         f"class {a['class_agreement']:.3f}"))
        rt = r["ratios"]
        rows.append(("sweep", "fast / numba", f"{rt['fast_over_numba']:.2f}", "target >= 0.5",
                     ""))
        if "matched_over_numba" in rt:
            rows.append(("sweep", "matched accuracy (dopri5 7e-7) / numba",
                         f"{rt['matched_over_numba']:.2f}",
                         "target >= 0.5 at equal or better accuracy",
                         "every error statistic at or below Numba's: "
                         + ("yes" if r.get("matched_at_or_below_numba") else "no")))
        rows.append(("sweep", "vmap / numba", f"{rt['vmap_over_numba']:.3f}", "", ""))
        rows.append(("sweep", "fast / solve_ivp", f"{rt['fast_over_solve_ivp']:.0f}",
                     "target >= 200", ""))
    for name, r in results.items():
        if "error" in r:
            rows.append((name, "FAILED", r["error"], "", ""))
    return rows


def markdown(rows, headers) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)


HEADERS = ("benchmark", "measurement", "value", "comparator", "accuracy")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="short smoke run of every benchmark")
    p.add_argument("--json", default=str(HERE / "results.json"),
                   help="where to write the collected results (default benchmarks/results.json)")
    p.add_argument("--only", nargs="+", choices=BENCHMARKS + OPTIONAL,
                   help="run only these benchmarks")
    p.add_argument("--markdown", action="store_true",
                   help="print the summary as a Markdown table (for README.md)")
    p.add_argument("--from-json", metavar="FILE",
                   help="summarise a results file written earlier instead of running")
    args = p.parse_args(argv)
    if args.from_json:
        results = json.loads(pathlib.Path(args.from_json).read_text())["results"]
        rows = summary_rows(results)
        print(markdown(rows, HEADERS) if args.markdown else table(rows, HEADERS))
        return 0
    names = args.only or BENCHMARKS
    print(header("run_all.py"), flush=True)
    results = {}
    for name in names:
        print(f"== bench_{name}.py{' --quick' if args.quick else ''}", flush=True)
        results[name] = run_one(name, args.quick)
    collected = {"machine": machine(), "quick": args.quick, "results": results}
    write_json(args.json, collected)
    print()
    rows = summary_rows(results)
    print(markdown(rows, HEADERS) if args.markdown else table(rows, HEADERS))
    print(f"\nresults: {args.json}")
    return 1 if any("error" in r for r in results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
