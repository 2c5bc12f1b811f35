"""Shared helpers of the benchmark scripts: float64, timing, machine description, JSON.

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


def enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)
    return jax


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="a short smoke run (fewer repeats)")
    p.add_argument("--json", metavar="FILE", help="write the results to FILE (JSON)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed repeats per measurement (default 5, 3 with --quick)")
    return p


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
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": model, "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
            else os.cpu_count(), "python": platform.python_version(),
            "date": datetime.date.today().isoformat(),
            # The machine is shared: the load says how much of it the benchmark had.
            "loadavg_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    for name in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "scipy", "numba"):
        try:
            mod = __import__(name)
            info[name] = getattr(mod, "__version__", "?")
        except ImportError:
            info[name] = None
    try:
        import jax

        info["jax_devices"] = [str(d) for d in jax.devices()]
    except Exception:  # pragma: no cover
        pass
    return info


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
