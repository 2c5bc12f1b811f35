"""Benchmark: the docs/model.md right-hand side ``pj.vector_field``, one call and batched, against
the Numba comparator (``numba_model.rhs``) and the NumPy one (``numba_model.rhs_numpy``).

    python benchmarks/bench_vector_field.py [--quick] [--json FILE] [--batch 4096]

Measures: the latency of one jitted call from Python (dispatch included; with the system as an
argument, as the public signature has it, and with the system closed over), the cost per state of
a jitted ``vmap`` over a batch of random states, and the same for Numba (a loop over the batch
inside one compiled call, and one call from Python). Accuracy: the largest difference between
the JAX and Numba derivatives over the batch, relative to the size of each derivative.
"""

from __future__ import annotations

import time

import _common
from _common import (aot_compile, enable_x64, fmt_time, interleaved, machine, parachute,
                     repeats, table, timed)

jax = enable_x64()
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import paradyn_jax as pj  # noqa: E402


def random_states(system, n, seed=0):
    """Release-like states: speeds about V_e, rates up to ~1 rad/s, any attitude."""
    rng = np.random.default_rng(seed)
    ys = np.empty((n, 13))
    ys[:, 0:3] = rng.normal(0.0, 2.0, (n, 3)) + np.array([0.0, 0.0, 6.0])
    ys[:, 3:6] = rng.normal(0.0, 0.5, (n, 3))
    q = rng.normal(size=(n, 4))
    ys[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    ys[:, 10:13] = rng.normal(0.0, 10.0, (n, 3))
    ys[0, [0, 1, 3, 4]] = 0.0     # one exact alpha = 0
    return ys


def run(args) -> dict:
    import numba_model as nm

    R = repeats(args)
    n = args.batch if not args.quick else min(args.batch, 1024)
    system = parachute()
    p = nm.params_from_system(system)
    ys = random_states(system, n)
    y1 = jnp.asarray(ys[1])
    ys_j = jnp.asarray(ys)
    t = jnp.zeros(())

    # JAX, one call.
    one = jax.jit(pj.vector_field)
    _, one_compile = aot_compile(one, t, y1, system)
    # Time the jitted function (its C++ dispatch path), warmed by a first call.
    one(t, y1, system).block_until_ready()
    calls = 200 if args.quick else 2000
    one_s, _, _ = timed(one, t, y1, system, repeats=R, number=calls)

    # JAX, one call with the system closed over (constants in the program, no pytree to
    # flatten at dispatch: what a caller who jits a closure pays).
    closed = jax.jit(lambda t, y: pj.vector_field(t, y, system))
    closed(t, y1).block_until_ready()
    closed_s, _, _ = timed(closed, t, y1, repeats=R, number=calls)

    # JAX, batched.
    many = jax.jit(jax.vmap(pj.vector_field, in_axes=(None, 0, None)))
    _, many_compile = aot_compile(many, t, ys_j, system)
    many(t, ys_j, system).block_until_ready()
    many_s, _, dy_jax = timed(many, t, ys_j, system, repeats=R, number=10)

    # Numba: compile, one call from Python, a compiled loop over the batch.
    t0 = time.perf_counter()
    nm.rhs(ys[1], p)
    nb_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = np.empty_like(ys)
    nm.rhs_many(ys, p, out)
    nb_compile += time.perf_counter() - t0
    nb_one_s, _, _ = timed(nm.rhs, ys[1], p, repeats=R, number=calls)
    nb_many_s, _, _ = timed(nm.rhs_many, ys, p, out, repeats=R, number=10)
    # The batched ratio, round-robin (a load change hits both sides).
    rr = interleaved({"jax": lambda: [many(t, ys_j, system).block_until_ready()
                                      for _ in range(10)],
                      "numba": lambda: [nm.rhs_many(ys, p, out) for _ in range(10)]},
                     repeats=R)

    # NumPy (what solve_ivp calls).
    np_one_s, _, _ = timed(nm.rhs_numpy, 0.0, ys[1], p, repeats=R, number=max(20, calls // 10))

    dy = np.asarray(dy_jax)
    scale = np.abs(dy) + np.linalg.norm(dy, axis=1, keepdims=True)
    err_nb = float(np.max(np.abs(out - dy) / scale))
    dy_np = np.array([nm.rhs_numpy(0.0, y, p) for y in ys[:256]])
    err_np = float(np.max(np.abs(dy_np - dy[:256]) / scale[:256]))

    return {
        "benchmark": "vector_field", "machine": machine(), "batch": n, "repeats": R,
        "jax_one_call_s": one_s, "jax_one_compile_s": one_compile,
        "jax_one_call_closed_s": closed_s,
        "jax_batched_s": many_s, "jax_batched_ns_per_state": many_s / n * 1e9,
        "jax_batched_compile_s": many_compile,
        "numba_one_call_s": nb_one_s, "numba_batched_ns_per_state": nb_many_s / n * 1e9,
        "numba_compile_s": nb_compile, "numpy_one_call_s": np_one_s,
        "max_rel_diff_numba_vs_jax": err_nb, "max_rel_diff_numpy_vs_jax": err_np,
        "ratio_numba_over_jax_per_state": rr["numba"]["ratio_to_first"],
    }


def report(r: dict) -> str:
    rows = [
        ("JAX jit, one call", fmt_time(r["jax_one_call_s"]), fmt_time(r["jax_one_compile_s"]),
         "reference"),
        ("JAX jit, one call, system closed over", fmt_time(r["jax_one_call_closed_s"]), "-",
         "reference"),
        (f"JAX jit(vmap), {r['batch']} states", f"{r['jax_batched_ns_per_state']:.0f} ns/state",
         fmt_time(r["jax_batched_compile_s"]), "reference"),
        ("Numba, one call", fmt_time(r["numba_one_call_s"]), fmt_time(r["numba_compile_s"]),
         f"{r['max_rel_diff_numba_vs_jax']:.1e}"),
        (f"Numba loop, {r['batch']} states", f"{r['numba_batched_ns_per_state']:.0f} ns/state",
         "(same)", f"{r['max_rel_diff_numba_vs_jax']:.1e}"),
        ("NumPy, one call", fmt_time(r["numpy_one_call_s"]), "-",
         f"{r['max_rel_diff_numpy_vs_jax']:.1e}"),
    ]
    return (table(rows, ("vector field", "time (median)", "compile", "max rel diff vs JAX"))
            + f"\nbatched time per state, Numba / JAX (round-robin): "
              f"{r['ratio_numba_over_jax_per_state']:.2f}")


def main(argv=None) -> int:
    return _common.main("vector_field", __doc__, run, report, argv,
                        arguments=lambda p: p.add_argument("--batch", type=int, default=4096))


if __name__ == "__main__":
    raise SystemExit(main())
