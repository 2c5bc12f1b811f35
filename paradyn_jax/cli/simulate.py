"""``paradyn simulate CONFIG --theta0 DEG --t1 S --out FILE``: one trajectory to HDF5 or CSV."""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np

from ..errors import CommandError, SolveError
from .common import add_solver_args, enable_x64, solver_record

STATE_NAMES = ("u", "v", "w", "p", "q", "r", "q0", "q1", "q2", "q3", "x_N", "y_E", "z_D")


def register(sub) -> None:
    p = sub.add_parser("simulate", help="integrate one trajectory and write it to .h5 or .csv",
                       description="Integrate one trajectory from the docs/model.md section 9 start "
                                   "(pitched by --theta0, vertical air-relative velocity V_e).")
    p.add_argument("config", help="system configuration (JSON, docs/model.md section 8)")
    p.add_argument("--theta0", type=float, default=30.0, help="release pitch, deg (default 30)")
    p.add_argument("--phi0", type=float, default=0.0, help="release roll, deg (default 0)")
    p.add_argument("--t1", type=float, default=60.0, help="end time, s (default 60)")
    p.add_argument("--dt", type=float, default=0.01, help="output interval, s (default 0.01)")
    p.add_argument("--out", required=True, help="output file: .h5 or .csv")
    add_solver_args(p, "TRAJECTORY")
    p.set_defaults(run=run)


#: The solver outcomes the trajectory program reports, by index.
_RESULTS = ("successful", "max_steps_reached", "singular", "breakdown", "dt_min_reached",
            "event_occurred")


def _trajectory(system, ts, theta0_deg, phi0_deg, solver_items):
    """The release, the solve and the angles as one program (one trace and one compile, or
    one stored program: :mod:`paradyn_jax.exported`), as a dict of arrays. The solver is
    the items of its plain record (:func:`.common.solver_record`), so that finding the
    stored program needs no diffrax object."""
    import diffrax

    import paradyn_jax as pj
    from ..solver_config import SolverConfig

    config = SolverConfig.from_record(dict(solver_items))

    y0 = pj.initial_state(system, theta0_deg, phi0_deg=phi0_deg)
    sol = pj.simulate(system, y0, ts, config=config, throw=False)
    code = len(_RESULTS)  # "failed"
    for i, name in reversed(list(enumerate(_RESULTS))):
        member = getattr(diffrax.RESULTS, name, None)
        if member is not None:
            code = jnp.where(sol.result == member, i, code)
    return {"ys": sol.ys, "result": code, "num_steps": sol.num_steps,
            "euler": sol.euler_angles(), "tilt": sol.tilt()}


def run(args) -> int:
    enable_x64()
    import paradyn_jax as pj
    from ..io import atomic_path

    out = args.out
    if not (out.endswith(".h5") or out.endswith(".csv")):
        raise CommandError(f"--out {out}: must end in .h5 or .csv")
    for name in ("theta0", "phi0", "t1", "dt"):
        if not math.isfinite(getattr(args, name)):
            raise CommandError(f"--{name}: must be finite")
    if not args.t1 > 0 or not args.dt > 0:
        raise CommandError("--t1 and --dt must be > 0")
    solve = solver_record(args)  # plain values: SolverConfig.to_record()'s form
    system = pj.load_system(args.config)
    n = int(round(args.t1 / args.dt)) + 1
    ts = np.linspace(0.0, args.t1, n)
    from ..cache import cacheable_errors

    from ..exported import call_stored

    dtype = system.D0.dtype
    with cacheable_errors():  # solved with throw=False and checked below
        res = call_stored("simulate", _trajectory,
                          (system, ts.astype(dtype), np.asarray(args.theta0, dtype),
                           np.asarray(args.phi0, dtype)), (tuple(solve.items()),))
    code = int(res["result"])
    if code != 0:
        status = _RESULTS[code] if code < len(_RESULTS) else "failed"
        raise SolveError(f"{args.config}: the solve failed ({status}); nothing written")
    ys, euler, tilt = np.asarray(res["ys"]), np.asarray(res["euler"]), np.asarray(res["tilt"])
    if not np.all(np.isfinite(ys)):
        raise SolveError(f"{args.config}: the trajectory is not finite; nothing written")
    config = json.dumps(pj.to_config(system))
    if out.endswith(".h5"):
        import h5py
        with atomic_path(out) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["config"] = config
                f.attrs["theta0_deg"] = args.theta0
                f.attrs["phi0_deg"] = args.phi0
                f.attrs["state_names"] = json.dumps(STATE_NAMES)
                f.attrs["solver_config"] = json.dumps(solve)
                f.attrs["solver"] = solve["solver"]
                f.attrs["rtol"], f.attrs["atol"] = solve["rtol"], solve["atol"]
                f.create_dataset("time", data=ts).attrs["units"] = "s"
                f.create_dataset("state", data=ys).attrs["units"] = "docs/model.md section 1 layout (SI)"
                for i, name in enumerate(("psi", "theta", "phi")):
                    f.create_dataset(name, data=euler[:, i]).attrs["units"] = "rad"
                f.create_dataset("tilt", data=tilt).attrs["units"] = "rad"
    else:
        header = ",".join(("t",) + STATE_NAMES + ("psi", "theta", "phi", "tilt"))
        table = np.column_stack([ts, ys, euler, tilt])
        with atomic_path(out) as tmp:
            np.savetxt(tmp, table, delimiter=",", header=header, comments="", fmt="%.17g")
    print(f"wrote {out}: {n} samples over {args.t1:g} s, {int(res['num_steps'])} solver steps")
    return 0
