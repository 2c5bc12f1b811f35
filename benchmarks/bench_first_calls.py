"""Benchmark: a Python user's first calls in a fresh process, XLA's loop emitters against its
fusion emitters.

The library compiles its programs on the CPU with XLA's loop emitters
(``paradyn_jax.compiled.CPU_COMPILER_OPTIONS``); ``PARADYN_LOOP_EMITTERS=0`` gives XLA's
defaults, the fusion emitters. Each side runs the same script in a fresh process with no
compilation cache (``PARADYN_COMPILATION_CACHE=0``, no ``JAX_COMPILATION_CACHE_DIR``), the two
sides round-robin, ``--repeats`` times. The script times, in order: the preset, its release
and a 60 s ``pj.simulate`` (saved every 0.1 s); ``pj.assess``; ``pj.trim``; the first
residual evaluation of an output-error fit of a synthetic 12 s drop (``fit.problem.Problem``,
mu11 and mu33 free); then, warm, the median of five further evaluations and trajectories.
The report gives each step's median and the ratio loop / fusion (< 1: the loop emitters are
faster), and the two sides' answers (step count, Table 1 damping ratio), which differ by
rounding only.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

from _common import main

SCRIPT = r"""
import json, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import paradyn_jax as pj
from fit.problem import Problem
from fit.synth import synthesize

out = {}
t = time.perf_counter()
system = pj.personnel("flat_circular", Cmq=-0.08)
y0 = pj.initial_state(system, 30.0)
ts = np.linspace(0.0, 60.0, 601)
sol = pj.simulate(system, y0, ts)
jax.block_until_ready(sol.ys)
out["first pj.simulate (preset, release, 60 s)"] = time.perf_counter() - t
t = time.perf_counter()
metrics = pj.assess(system)
out["first pj.assess"] = time.perf_counter() - t
t = time.perf_counter()
jax.block_until_ready(pj.trim(system))
out["first pj.trim"] = time.perf_counter() - t
drop = synthesize(pj.personnel("flat_circular", Cmq=-0.08, mu11=0.2, mu33=0.4),
                  theta0_deg=30.0, phi0_deg=10.0, seed=11, include_initial_state=False,
                  nominal={"mu11": 0.25, "mu33": 0.45}, t1=12.0, rate=25.0)
problem = Problem([drop], ["mu11", "mu33"])
t = time.perf_counter()
problem.evaluate(problem.x0)
out["first fit residual evaluation"] = time.perf_counter() - t

def warm(call):
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        call()
        runs.append(time.perf_counter() - t)
    return float(np.median(runs))

out["fit residual evaluation, warm"] = warm(lambda: problem.evaluate(problem.x0))
out["pj.simulate 60 s, warm"] = warm(lambda: jax.block_until_ready(pj.simulate(system, y0, ts).ys))
print(json.dumps({"times_s": out, "steps": int(sol.num_steps),
                  "damping_ratio": metrics["damping_ratio"]}))
"""

SIDES = {"loop emitters (default)": {}, "fusion emitters (PARADYN_LOOP_EMITTERS=0)":
         {"PARADYN_LOOP_EMITTERS": "0"}}


def _run_side(extra: dict) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR", "PARADYN_LOOP_EMITTERS")}
    env.update(PARADYN_COMPILATION_CACHE="0", **extra)
    out = subprocess.run([sys.executable, "-c", SCRIPT], check=True, env=env,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(args) -> dict:
    repeats = args.repeats or (2 if args.quick else 3)
    runs = {side: [] for side in SIDES}
    for _ in range(repeats):
        for side, extra in SIDES.items():
            runs[side].append(_run_side(extra))
    median = {side: {k: statistics.median(r["times_s"][k] for r in rs)
                     for k in rs[0]["times_s"]} for side, rs in runs.items()}
    answers = {side: {"steps": rs[0]["steps"], "damping_ratio": rs[0]["damping_ratio"]}
               for side, rs in runs.items()}
    return {"repeats": repeats, "median_s": median, "answers": answers, "runs": runs,
            "load_average": os.getloadavg()}


def report(r: dict) -> str:
    loop, fusion = list(SIDES)
    lines = [f"first calls, fresh processes without a compilation cache, median of "
             f"{r['repeats']} (round-robin), load average {r['load_average'][0]:.1f}",
             f"{'step':44s} {'loop':>9s} {'fusion':>9s} {'loop/fusion':>12s}"]
    for step, a in r["median_s"][loop].items():
        b = r["median_s"][fusion][step]
        unit, scale = ("ms", 1e3) if "warm" in step else ("s", 1.0)
        lines.append(f"{step:44s} {a * scale:8.2f}{unit:>1s} {b * scale:8.2f}{unit:>1s} "
                     f"{a / b:12.2f}")
    for side, ans in r["answers"].items():
        lines.append(f"{side}: {ans['steps']} steps, Table 1 damping ratio "
                     f"{ans['damping_ratio']:.10f}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main("first_calls", __doc__, run, report))
