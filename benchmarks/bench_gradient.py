"""Benchmark: the reverse-mode gradient of a trajectory loss against one forward solve.

    python benchmarks/bench_gradient.py [--quick] [--json FILE]

Loss: ``L(mu11, mu33, Cmq) = sum_k theta(t_k)^2`` over a 60 s trajectory of the flat circular
personnel parachute (theta0 = 30 deg, Tsit5, rtol 1e-6, atol 1e-8), saved every 0.1 s.
Measures the warm time of the loss alone (diffrax's ``diffeqsolve``, and this package's own
loop of the same method and controller, ``adjoint=StageJacobianAdjoint()`` without a
gradient), of ``jax.value_and_grad`` with this package's ``StageJacobianAdjoint`` (the
discrete adjoint with the stage Jacobians computed for blocks of steps at once), with diffrax's default
``RecursiveCheckpointAdjoint`` (``checkpoints=None``: the binomial schedule sized from
``max_steps``), with a tighter ``max_steps``, with one checkpoint per step (``checkpoints =
max_steps = 4096``: no recomputation), with ``BacksolveAdjoint``, and of forward mode
(``jax.jacfwd``; three parameters); the ratio gradient / forward (target < 4) against both
forward solves, timed round-robin (each round runs every variant once; the ratio is the median
over rounds). Accuracy: the
gradient against central finite differences of the loss solved at rtol = atol = 1e-11.
"""

from __future__ import annotations

import _common
from _common import (aot_compile, enable_x64, fmt_time, interleaved, machine, parachute,
                     repeats, table)

jax = enable_x64()
import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import paradyn_jax as pj  # noqa: E402
from paradyn_jax.kinematics import pitch  # noqa: E402

T1, DT = 60.0, 0.1
OWN_FORWARD = "forward (loss only, this package's loop)"
DIFFRAX_DEFAULT = "RecursiveCheckpointAdjoint() default, max_steps=100000"
#: The loss's solve: Tsit5, the I controller, diffrax's default adjoint; each variant below
#: changes its adjoint (and max_steps).
CONFIG = pj.SolverConfig("tsit5", rtol=1e-6, atol=1e-8, max_steps=100_000)
#: The loss that the finite differences take: Dopri8 at rtol = atol = 1e-11.
TIGHT = CONFIG.replace(solver="dopri8", rtol=1e-11, atol=1e-11, max_steps=1_000_000)
X0 = np.array([0.2, 0.4, -0.08])   # mu11, mu33, Cmq
NAMES = ("mu11", "mu33", "Cmq")


def make_loss(base, config=CONFIG):
    ts = jnp.linspace(0.0, T1, int(round(T1 / DT)) + 1)

    def loss(x):
        system = pj.replace(base, mu11=x[0], mu33=x[1], Cmq=x[2])
        y0 = pj.initial_state(system, 30.0)
        sol = pj.simulate(system, y0, ts, config=config)
        return jnp.sum(pitch(sol.ys[:, 6:10]) ** 2)

    return loss


#: The reverse-mode variants: the loss's configuration with another adjoint (and max_steps).
VARIANTS = {
    "StageJacobianAdjoint() (this package)":
        CONFIG.replace(adjoint=pj.StageJacobianAdjoint()),
    DIFFRAX_DEFAULT: CONFIG,
    "RecursiveCheckpointAdjoint() default, max_steps=4096": CONFIG.replace(max_steps=4096),
    "RecursiveCheckpointAdjoint(checkpoints=4096), max_steps=4096":
        CONFIG.replace(adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=4096),
                       max_steps=4096),
    "BacksolveAdjoint (continuous adjoint, same tolerances)":
        CONFIG.replace(adjoint=diffrax.BacksolveAdjoint(
            stepsize_controller=CONFIG.stepsize_controller)),
}
#: This package's loop without a gradient (its forward), and forward mode (``jax.jacfwd``).
OWN = VARIANTS["StageJacobianAdjoint() (this package)"]
FORWARD_MODE = CONFIG.replace(adjoint=diffrax.ForwardMode())


def run(args) -> dict:
    R = repeats(args)
    base = parachute()
    x = jnp.asarray(X0)

    out = {"benchmark": "gradient", "machine": machine(), "repeats": R,
           "loss": "sum theta(t_k)^2, t_k every 0.1 s over 60 s", "parameters": NAMES,
           "point": X0.tolist(), "rtol": CONFIG.rtol, "atol": CONFIG.atol, "variants": {}}

    fwd = jax.jit(make_loss(base))
    _, c = aot_compile(fwd, x)
    L = fwd(x).block_until_ready()
    out["forward_compile_s"] = c
    out["loss_value"] = float(L)
    # Steps of the forward solve.
    sysx = pj.replace(base, mu11=X0[0], mu33=X0[1], Cmq=X0[2])
    out["forward_steps"] = int(pj.simulate(sysx, pj.initial_state(sysx, 30.0),
                                           jnp.array([0.0, T1]), config=CONFIG).num_steps)

    variants = VARIANTS
    if args.quick:
        variants = dict(list(variants.items())[:2])
    own = jax.jit(make_loss(base, OWN))
    _, out["own_forward_compile_s"] = aot_compile(own, x)
    own(x).block_until_ready()
    fns = {"forward": lambda: fwd(x), OWN_FORWARD: lambda: own(x)}
    compile_s = {}
    for name, config in variants.items():
        g = jax.jit(jax.value_and_grad(make_loss(base, config)))
        _, compile_s[name] = aot_compile(g, x)
        g(x)
        fns[name] = (lambda g=g: g(x))
    # Forward mode: 3 tangents through the solve (no adjoint needed).
    name = "jacfwd (ForwardMode)"
    jf = jax.jit(jax.jacfwd(make_loss(base, FORWARD_MODE)))
    _, compile_s[name] = aot_compile(jf, x)
    jf(x)
    fns[name] = lambda: jf(x)

    # Round-robin timing: the ratios are per round, so a load change hits both sides.
    times = interleaved(fns, repeats=R)
    out["forward_s"] = times["forward"]["median_s"]
    out["forward_samples_s"] = times["forward"]["samples_s"]
    out["own_forward_s"] = times[OWN_FORWARD]["median_s"]
    out["own_forward_samples_s"] = times[OWN_FORWARD]["samples_s"]
    own_samples = times[OWN_FORWARD]["samples_s"]
    grads = {}
    for name in fns:
        if name in ("forward", OWN_FORWARD):
            continue
        res = fns[name]()
        gr = np.asarray(res[1] if isinstance(res, tuple) else res)
        grads[name] = gr
        out["variants"][name] = {"run_s": times[name]["median_s"],
                                 "samples_s": times[name]["samples_s"],
                                 "compile_s": compile_s[name],
                                 "ratio_to_forward": times[name]["ratio_to_first"],
                                 "ratio_of_min_to_forward": times[name]["ratio_of_min"],
                                 "ratio_to_own_forward": float(np.median(
                                     np.asarray(times[name]["samples_s"]) /
                                     np.asarray(own_samples))),
                                 "grad": gr.tolist()}

    # Central finite differences of the tightly solved loss.
    tight = jax.jit(make_loss(base, TIGHT))
    h = np.array([1e-4, 1e-4, 1e-5]) if not args.quick else np.array([1e-3, 1e-3, 1e-4])
    fd = np.empty(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h[i]
        fd[i] = (float(tight(jnp.asarray(X0 + e))) - float(tight(jnp.asarray(X0 - e)))) / (2 * h[i])
    out["finite_difference"] = {"grad": fd.tolist(), "h": h.tolist(),
                                "solver": "dopri8 rtol=atol=1e-11"}
    g_tight = np.asarray(jax.jit(jax.grad(tight))(x))
    out["grad_tight_adjoint"] = g_tight.tolist()
    # Errors relative to the size of the gradient (|grad| spans two decades over the three).
    norm = float(np.linalg.norm(fd))
    out["rel_err_tight_grad_vs_fd"] = float(np.max(np.abs(g_tight - fd)) / norm)
    for name, gr in grads.items():
        out["variants"][name]["rel_err_vs_fd"] = float(np.max(np.abs(gr - fd)) / norm)
    best = min(out["variants"].items(), key=lambda kv: kv[1]["run_s"])
    out["best"] = best[0]
    out["best_ratio"] = best[1]["ratio_to_forward"]
    out["best_ratio_to_own_forward"] = best[1]["ratio_to_own_forward"]
    out["diffrax_default_ratio"] = out["variants"][DIFFRAX_DEFAULT]["ratio_to_forward"]
    return out


def report(r: dict) -> str:
    rows = [("forward (loss only, diffeqsolve)", fmt_time(r["forward_s"]),
             fmt_time(r["forward_compile_s"]), "1.00", "-", "-"),
            (OWN_FORWARD, fmt_time(r["own_forward_s"]), fmt_time(r["own_forward_compile_s"]),
             f"{r['own_forward_s'] / r['forward_s']:.2f}", "1.00", "-")]
    for name, v in r["variants"].items():
        rows.append((name, fmt_time(v["run_s"]), fmt_time(v["compile_s"]),
                     f"{v['ratio_to_forward']:.2f}", f"{v['ratio_to_own_forward']:.2f}",
                     f"{v['rel_err_vs_fd']:.1e}"))
    text = table(rows, ("gradient of sum theta^2 (3 params)", "run (median)", "compile",
                        "/ forward", "/ own forward", "err vs FD / |FD|"))
    text += (f"\nforward solve: {r['forward_steps']} steps; FD of the 1e-11 loss "
             f"{np.array(r['finite_difference']['grad'])}; reverse-mode gradient of the 1e-11 "
             f"loss vs FD: {r['rel_err_tight_grad_vs_fd']:.1e}")
    return text


def main(argv=None) -> int:
    return _common.main("gradient", __doc__, run, report, argv,
                        configs={"loss": CONFIG, **VARIANTS, OWN_FORWARD: OWN,
                                 "jacfwd": FORWARD_MODE, "finite differences": TIGHT})


if __name__ == "__main__":
    raise SystemExit(main())
