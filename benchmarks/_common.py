"""Shared pieces of the benchmark scripts: the command line, host devices, float64, the
benchmark parachute and sweep cases, timing, the header (machine, device, solver
configuration), JSON.

Timing rules (``benchmarks/README.md``): warm-up first, compile time reported apart from run
time, ``block_until_ready`` on every JAX result, the median of repeats, the comparator run in
the same process, accuracy stated beside speed.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import platform
import statistics
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))


#: Host devices (``jax_num_cpu_devices``) and Numba threads of the sweep benchmarks.
DEFAULT_DEVICES = 2
#: The sweep benchmarks' cases: seed, release pitch (deg), end of each record (s).
SEED, THETA0, T1 = 0, 30.0, 60.0


def host_devices(argv=None) -> int:
    """Read ``--devices`` from the command line and give JAX that many host (CPU) devices.

    Call before JAX computes anything (the count is fixed when its backend starts), so before
    :func:`main` parses the rest."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--devices", type=int, default=DEFAULT_DEVICES)
    known, _ = p.parse_known_args(sys.argv[1:] if argv is None else argv)
    import jax

    jax.config.update("jax_num_cpu_devices", known.devices)
    return known.devices


def chosen_host_devices(argv=None) -> int | None:
    """Read ``--devices`` from the command line and, only where it is given, give JAX that
    many host (CPU) devices; returns it, or None where it is not given: then nothing is set
    and ``import paradyn_jax`` applies its every-core rule (``paradyn_jax.devices``), as for
    a user's script that sets no flag.

    Call before JAX computes anything (the count is fixed when its backend starts)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--devices", type=int, default=None)
    known, _ = p.parse_known_args(sys.argv[1:] if argv is None else argv)
    if known.devices is None:
        return None
    import jax

    jax.config.update("jax_num_cpu_devices", known.devices)
    return known.devices


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity mask)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def per_round_ratio(times: dict, num: str, den: str) -> float:
    """The median over rounds of ``time[num] / time[den]`` from :func:`interleaved`'s
    samples (both timed in every round)."""
    return statistics.median(a / b for a, b in zip(times[num]["samples_s"],
                                                   times[den]["samples_s"]))


def enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)
    return jax


def parser(description: str, *, cases=None, devices=False) -> argparse.ArgumentParser:
    """The options every script takes; ``cases=(full, quick)`` adds ``--cases`` with those
    defaults, ``devices`` adds ``--devices`` (read early by :func:`host_devices`)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="a short smoke run (fewer repeats)")
    p.add_argument("--json", metavar="FILE", help="write the results to FILE (JSON)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed repeats per measurement (default 5, 3 with --quick)")
    if cases:
        p.add_argument("--cases", type=int, default=None,
                       help=f"number of cases (default {cases[0]}, {cases[1]} with --quick)")
    if devices:
        p.add_argument("--devices", type=int, default=DEFAULT_DEVICES,
                       help=f"host devices (and Numba threads) (default {DEFAULT_DEVICES})")
    return p


def main(name: str, doc: str, run, report, argv=None, *, configs=None, cases=None,
         devices=False, arguments=None) -> int:
    """The command line of a benchmark script: parse the options (:func:`parser`; ``arguments``
    adds the script's own), print the header (:func:`header`), ``run(args)``, print
    ``report(result)`` and write the result (with the configurations) to ``--json``.

    ``configs``: name -> :class:`paradyn_jax.SolverConfig` the script solves with, or a
    function of the parsed options that returns them."""
    p = parser(doc.splitlines()[0], cases=cases, devices=devices)
    if arguments is not None:
        arguments(p)
    args = p.parse_args(argv)
    if cases and args.cases is None:
        args.cases = cases[1] if args.quick else cases[0]
    configs = configs(args) if callable(configs) else (configs or {})
    print(header(f"bench_{name}", configs), flush=True)
    r = run(args)
    r["configs"] = {k: config_record(c) for k, c in configs.items()}
    print(report(r))
    write_json(args.json, r)
    return 0


def parachute():
    """The benchmark system: the flat circular personnel parachute, Cmq = -0.08, the
    ``kirchhoff`` added-mass formulation."""
    import paradyn_jax as pj

    return pj.personnel("flat_circular", Cmq=-0.08, formulation="kirchhoff")


def sweep_cases(n: int, seed: int = SEED) -> dict:
    """The sweep benchmarks' ``n`` cases: ``mu11`` uniform in [0, 0.5], ``mu33`` uniform in
    [0, 1] (NumPy's default generator, ``seed``)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    mu11 = rng.uniform(0.0, 0.5, n)
    return {"mu11": mu11, "mu33": rng.uniform(0.0, 1.0, n)}


def repeats(args, default=5, quick=3) -> int:
    return args.repeats if args.repeats else (quick if args.quick else default)


def block(x):
    """``block_until_ready`` on every array leaf of ``x``; returns ``x``."""
    import jax

    return jax.block_until_ready(x)


def timed(fn, *args, repeats=5, number=1, **kw):
    """Median and all samples of the wall time (s) of ``number`` calls of ``fn``, per call;
    results are blocked. ``fn`` must already be warm."""
    samples = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            out = block(fn(*args, **kw))
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples), samples, out


def interleaved(fns: dict, repeats=5):
    """Time warm zero-argument callables round-robin: every round calls each once, so that
    load changes on a shared machine hit all of them alike. Returns ``{name: {"median_s",
    "samples_s", "ratio_to_first"}}`` where ``ratio_to_first`` is the median over rounds of
    the time divided by that of the first callable in the same round; ``min_s`` and
    ``ratio_of_min`` (the best times, which contention only lengthens) are given beside."""
    names = list(fns)
    samples = {n: [] for n in names}
    for _ in range(repeats):
        for n in names:
            t0 = time.perf_counter()
            block(fns[n]())
            samples[n].append(time.perf_counter() - t0)
    first = samples[names[0]]
    return {n: {"median_s": statistics.median(v), "samples_s": v, "min_s": min(v),
                "ratio_to_first": statistics.median(a / b for a, b in zip(v, first)),
                "ratio_of_min": min(v) / min(first)}
            for n, v in samples.items()}


def first_call(fn, *args, **kw):
    """Wall time (s) of a first (compiling) call and its blocked result."""
    t0 = time.perf_counter()
    out = block(fn(*args, **kw))
    return time.perf_counter() - t0, out


def aot_compile(jitted, *args):
    """Lower and compile a ``jax.jit`` function for ``args``: ``(compiled, seconds)``."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def machine() -> dict:
    """CPU model, usable cores, library versions, date."""
    model = platform.processor() or ""
    family = vectors = None
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name":
                    model = value.strip()
                elif key == "cpu family":
                    family = value.strip()
                elif key == "model" and family is not None:
                    family = f"{family}/{value.strip()}"
                elif key in ("flags", "Features"):
                    flags = set(value.split())
                    # The widest vectors the lanes can use (ratios to a scalar loop hang on it).
                    vectors = next((isa for isa in ("avx512f", "avx2", "sse2", "asimd")
                                    if isa in flags), None)
                elif not line.strip():
                    break  # the first processor's entry is enough
    except OSError:
        pass
    cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
             else os.cpu_count())
    info = {"cpu": model, "cpu_family_model": family, "vector_isa": vectors, "cores": cores,
            "python": platform.python_version(),
            "date": datetime.date.today().isoformat(),
            # The machine is shared: the load says how much of it the benchmark had.
            "loadavg_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    for name in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "scipy", "numba"):
        try:
            mod = __import__(name)
            info[name] = getattr(mod, "__version__", "?")
        except ImportError:
            info[name] = None
    info.update(device())
    return info


def device() -> dict:
    """The JAX devices the benchmark runs on: platform, kind and count."""
    import jax

    ds = jax.devices()
    return {"platform": ds[0].platform, "device_kind": ds[0].device_kind,
            "device_count": len(ds), "jax_devices": [str(d) for d in ds]}


def config_record(config) -> dict:
    """The settings of a :class:`paradyn_jax.SolverConfig`, the adjoint by its type."""
    rec = config.settings()
    rec["adjoint"] = type(rec["adjoint"]).__name__
    return rec


def header(title: str, configs: dict | None = None) -> str:
    """The first lines a script prints: devices, machine, load, versions and, unless
    ``configs`` is None, every solver configuration it uses (``repr``)."""
    m = machine()
    load = f", load {m['loadavg_1_5_15'][0]:.1f}" if m["loadavg_1_5_15"] else ""
    isa = m["vector_isa"] or "vector ISA unknown"
    lines = [(f"{title}: {m['device_count']} x {m['device_kind']} ({m['platform']}); "
              f"{m['cpu']} ({isa}), {m['cores']} cores{load}"),
             f"  jax {m['jax']}, diffrax {m['diffrax']}, numba {m['numba']}; {m['date']}"]
    if configs is not None:
        lines += [f"  {k}: {c!r}" for k, c in configs.items()] or ["  solver: none (no solve)"]
    return "\n".join(lines)


def write_json(path, results: dict) -> None:
    if not path:
        return
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(results, indent=2, default=_jsonable) + "\n")
    os.replace(tmp, path)


def _jsonable(x):
    try:
        import numpy as np

        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(x)


def fmt_time(s: float) -> str:
    if s != s:
        return "nan"
    if s < 1e-6:
        return f"{s * 1e9:.0f} ns"
    if s < 1e-3:
        return f"{s * 1e6:.1f} us"
    if s < 1:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def table(rows, headers) -> str:
    """A plain-text table."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
