"""Batched large-disturbance sweeps (docs/model.md section 9 over many parameter cases).

Two engines compute the same per-case metrics:

``method="lanes"`` (default)
    A pool of *lanes*. Each lane steps its own case with the solver's Butcher tableau (for
    FSAL explicit methods such as Tsit5 the stages are written out, which XLA fuses far better
    than a loop over stages; other solvers use their own diffrax step) and diffrax's PID
    step-size controller, feeds every accepted step to the online tracker of
    :mod:`paradyn_jax.assessment` (no trajectory is kept), and takes the next case from the
    queue as soon as its case finishes. Plain ``vmap`` over ``diffeqsolve`` runs every case in
    lockstep until the slowest finishes (the slowest case of a random (mu11, mu33) batch takes
    about 4x the mean number of steps); lanes keep the hardware busy instead. Lanes carry
    over from one chunk of cases to the next, so the pool drains once per sweep, not per chunk.
    The batch is sharded over all local devices (``jax.shard_map``): each device runs its own
    pool on its share of every chunk.

``method="vmap"``
    The reference: ``jax.vmap`` of :func:`paradyn_jax.assessment.assess_arrays` (diffeqsolve
    with samples every ``dt``), in chunks.

A case that fails (too many steps, a non-finite state, non-physical parameters) is recorded
with its status and the sweep goes on.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from .aero import descent_speed, system_aero_pieces
from .assessment import (CLASSES, DIVERGENCE_TILT_DEG, DIVERGENT, angle_of_attack,
                         assess_arrays, pitch_terms, tracker_finalize, tracker_init,
                         tracker_segment)
from .config import validate_config, to_config
from .eom import prepare_system, vector_field
from .runge_kutta import explicit_step, explicit_tableau
from .simulate import initial_state, make_solver
from .system import System, replace, replaceable_names

#: Status of a case, by code (the ``status`` output holds the names).
STATUSES = ("successful", "max_steps_reached", "solver_failed", "stopped_tumbling",
            "invalid_parameters")
SUCCESSFUL, MAX_STEPS, SOLVER_FAILED, STOPPED_TUMBLING, INVALID = range(5)

#: Per-case outputs of :func:`sweep` besides ``class`` and ``status``.
METRICS = ("damping_ratio", "period_s", "amplitude_deg", "cycles", "final_alpha_deg",
           "descent_speed", "steps")

_ALIASES = {"theta0": "theta0_deg"}


def sweepable_names(system: System) -> list[str]:
    """Names a sweep case may set: every numeric value of :func:`paradyn_jax.replace`
    except the wind vector, plus ``theta0_deg``."""
    return [n for n in replaceable_names(system) if n != "wind_ned"] + ["theta0_deg"]


def _case_arrays(system: System, cases: Mapping) -> tuple[dict, int]:
    names = sweepable_names(system)
    out = {}
    n = None
    for key, value in cases.items():
        name = _ALIASES.get(key, key)
        if name not in names:
            raise ValueError(f"cases.{key}: unknown sweep value (known: {', '.join(names)})")
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim != 1:
            raise ValueError(f"cases.{key}: must be a 1-D array, has shape {arr.shape}")
        if n is not None and arr.shape[0] != n:
            raise ValueError(f"cases.{key}: has {arr.shape[0]} entries, others have {n}")
        n = arr.shape[0]
        out[name] = arr
    if n is None or n == 0:
        raise ValueError("cases: at least one non-empty array is needed")
    return out, n


def case_validity(system: System, values: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """Which cases are physical (finite numbers, non-negative masses and ratios, D0 > 0,
    ``M_B + A`` positive definite), checked in NumPy with the rules of the configuration
    loader. Returns a boolean array (n,)."""
    base = to_config(system)
    ok = np.ones(n, bool)
    for v in values.values():
        ok &= np.isfinite(v)

    def col(name, default):
        return values.get(name, np.full(n, default))

    bodies = base["bodies"]
    mass = np.stack([col(f"{b['name']}_mass", b["mass"]) for b in bodies])
    z = np.stack([col(f"{b['name']}_z", b["z"]) for b in bodies])
    Ixx_i = np.stack([col(f"{b['name']}_Ixx", b["Ixx"]) for b in bodies])
    Izz_i = np.stack([col(f"{b['name']}_Izz", b["Izz"]) for b in bodies])
    ok &= np.all(mass >= 0, axis=0) & np.all(Ixx_i >= 0, axis=0) & np.all(Izz_i >= 0, axis=0)
    am = base["added_mass"]
    mu = {k: col(k, am[k]) for k in am}
    for k in ("mu11", "mu33", "mu55", "mu66"):
        ok &= mu[k] >= 0
    ok &= col("D0", base["canopy"]["D0"]) > 0
    ok &= col("rho", base["environment"]["rho"]) >= 0
    if system.formulation == "tory_ayres":
        ok &= mu["mu15"] == 0
    m = mass.sum(0)
    ok &= m > 0
    K1 = (mass * z).sum(0)
    Ixx = (Ixx_i + mass * z**2).sum(0)
    Izz = Izz_i.sum(0)
    z_s = z[system.store_index]
    scale = 0.0 if system.formulation == "none" else 1.0
    A11, A33 = scale * mu["mu11"] * m, scale * mu["mu33"] * m
    A55, A15 = scale * mu["mu55"] * m * z_s**2, scale * mu["mu15"] * m * z_s
    A66 = scale * mu["mu66"] * Izz
    with np.errstate(invalid="ignore"):
        det = (m + A11) * (Ixx + A55) - (K1 + A15) ** 2
        ok &= (m + A11 > 0) & (m + A33 > 0) & (Izz + A66 > 0)
        ok &= det > 1e-12 * np.abs((m + A11) * (Ixx + A55))
    return ok


# -- the lane engine ---------------------------------------------------------------------


class _Lanes(NamedTuple):
    """The pool: every field has a leading lane axis."""

    case_id: Array        # int32, -1 when idle
    pending: Array        # bool: finished, result not yet collected
    status: Array         # int32 status code once finished
    values: dict          # the case's swept values
    t: Array
    tnext: Array
    y: Array              # (L, 13)
    theta: Array          # pitch and its rate at y (kept to avoid recomputing them)
    theta_dot: Array
    solver_state: object
    controller_state: object
    tracker: object
    steps: Array


def _system_of(base: System, values: dict) -> System:
    return replace(base, **{k: v for k, v in values.items() if k != "theta0_deg"})


class _Engine:
    """One compiled lane pool for a given base system, swept names and settings."""

    def __init__(self, system: System, names: tuple, *, rtol, atol, solver, lanes, dt0,
                 theta0_deg, mesh, pcoeff, icoeff):
        self.system = system
        self.names = names
        self.lanes = int(lanes)
        self.dt0 = float(dt0)
        self.burst = 16  # steps between refills
        self.theta0_deg = float(theta0_deg)
        self.solver = make_solver(solver)
        # FSAL explicit tableaus (Tsit5, Dopri5, Dopri8) are stepped stage by stage
        # (paradyn_jax.runge_kutta); any other solver by its own diffrax step.
        self.tableau = explicit_tableau(self.solver)
        self.controller = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff,
                                                icoeff=icoeff)
        self.term = diffrax.ODETerm(vector_field)
        self.mesh = mesh
        # One jitted function for the batched lane initialisation: the idle pool's shapes
        # (empty_lanes) and the refill inside the pool program then share one trace.
        self._init_lanes = jax.jit(jax.vmap(self._init_lane, in_axes=(0, None, None, None)))
        self._call = None
        self._empty = None
        self.dtype = system.D0.dtype

    # per-lane pieces (vmapped) ----------------------------------------------------------
    def _init_lane(self, values, t1, base, aero):
        system = _system_of(base, values)
        theta0 = values.get("theta0_deg", jnp.asarray(self.theta0_deg, self.dtype))
        y0 = initial_state(system, theta0, speed=descent_speed(system, aero))
        system = prepare_system(system, aero)
        t0 = jnp.zeros((), self.dtype)
        error_order = self.solver.error_order(self.term)
        tnext, cstate = self.controller.init(self.term, t0, t1, y0, self.dt0, system,
                                             self.solver.func, error_order)
        if self.tableau is not None:
            sstate = vector_field(t0, y0, system)  # the FSAL stage of the first step
        else:
            sstate = self.solver.init(self.term, t0, tnext, y0, system)
        th, thd, tilt0 = pitch_terms(y0)
        tr = tracker_init(t0, th, y0[12])._replace(max_tilt=tilt0)
        return dict(t=t0, tnext=jnp.minimum(tnext, t1), y=y0, theta=th,
                    theta_dot=thd, solver_state=sstate, controller_state=cstate,
                    tracker=tr)

    def _step_lane(self, lane: _Lanes, t1, max_steps, base, aero) -> _Lanes:
        """One attempted step of one lane (a no-op for an idle or finished lane). ``t1`` (s)
        and ``max_steps`` are traced, as is the base system ``base``, so changing them does
        not recompile; ``aero``: the base's coefficient pieces, computed once per call."""
        system = prepare_system(_system_of(base, lane.values), aero)
        active = (lane.case_id >= 0) & ~lane.pending
        t, tnext, y = lane.t, lane.tnext, lane.y
        if self.tableau is not None:
            y1, y_err, fs = explicit_step(self.tableau, lambda ti, yi: vector_field(ti, yi, system),
                                          t, y, lane.solver_state, tnext - t)
            sstate = fs[-1]
        else:
            y1, y_err, _, sstate, _ = self.solver.step(self.term, t, tnext, y, system,
                                                       lane.solver_state, False)
        y_err = jnp.where(jnp.isnan(y_err), jnp.inf, y_err)
        error_order = self.solver.error_order(self.term)
        keep, t_new, tn, _, cstate, _ = self.controller.adapt_step_size(
            t, tnext, y, y1, system, y_err, error_order, lane.controller_state)
        keep = keep & jnp.all(jnp.isfinite(y1)) & active
        t_new = jnp.minimum(jnp.where(keep, t_new, t), t1)
        scale = jnp.maximum(1.0, jnp.abs(t1))
        tn = jnp.where(tn > t1 - 1e-12 * scale,
                       jnp.where(keep, t1, t_new + 0.5 * (t1 - t_new)), tn)
        th1, thd1, tilt1 = pitch_terms(y1)
        tr = tracker_segment(lane.tracker, t, lane.theta, lane.theta_dot, tnext, th1, thd1,
                             tilt1, y1[12], t1)
        sel = lambda a, b: jnp.where(keep, a, b)  # noqa: E731
        tracker = jax.tree.map(sel, tr, lane.tracker)
        steps = lane.steps + active.astype(lane.steps.dtype)
        done = keep & (t_new >= t1)
        tumbled = tracker.max_tilt > DIVERGENCE_TILT_DEG * np.pi / 180
        too_many = steps >= max_steps
        stalled = (tn - t_new) < 1e-10 * scale
        status = jnp.where(done, SUCCESSFUL,
                           jnp.where(tumbled, STOPPED_TUMBLING,
                                     jnp.where(too_many, MAX_STEPS, SOLVER_FAILED)))
        finished = active & (done | tumbled | too_many | stalled)
        return lane._replace(
            pending=lane.pending | finished,
            status=jnp.where(finished, status, lane.status),
            t=t_new, tnext=jnp.where(active, tn, tnext), y=sel(y1, y),
            theta=sel(th1, lane.theta), theta_dot=sel(thd1, lane.theta_dot),
            solver_state=jax.tree.map(sel, sstate, lane.solver_state),
            controller_state=jax.tree.map(lambda a, b: jnp.where(active, a, b), cstate,
                                          lane.controller_state),
            tracker=tracker, steps=steps)

    def _result_lane(self, lane: _Lanes, base):
        system = _system_of(base, lane.values)
        ok = (lane.status == SUCCESSFUL) | (lane.status == STOPPED_TUMBLING)
        m = tracker_finalize(lane.tracker, angle_of_attack(system, lane.y), ok)
        m["steps"] = lane.steps
        m["status"] = lane.status
        return m

    # the pool loop (per device) ---------------------------------------------------------
    def _pool(self, lanes: _Lanes, queue_ids, queue_values, drain, t1, max_steps, base):
        """Run the pool on one device's queue. Finished lanes wait as *pending* until the
        end of the burst, where their results are collected in one batch; with ``drain``
        the loop also runs the lanes still in flight to the end."""
        L = self.lanes
        C = queue_ids.shape[0]
        aero = system_aero_pieces(base)  # swept cases share the base's tables: once per call
        n_valid = jnp.sum(queue_ids >= 0).astype(jnp.int32)
        out_n = C + L
        template = jax.eval_shape(lambda: self._result_lane(jax.tree.map(lambda x: x[0], lanes),
                                                            base))
        out = {k: jnp.zeros((out_n,) + v.shape, v.dtype) for k, v in template.items()}
        out["case_id"] = jnp.full((out_n,), -1, jnp.int32)

        def collect(lanes, out, n_out):
            res = jax.vmap(self._result_lane, in_axes=(0, None))(lanes, base)
            done = lanes.pending
            slot = jnp.where(done, n_out + jnp.cumsum(done).astype(jnp.int32) - 1, out_n)
            out = {k: v.at[slot].set(lanes.case_id if k == "case_id" else res[k], mode="drop")
                   for k, v in out.items()}
            n_out = n_out + jnp.sum(done).astype(jnp.int32)
            lanes = lanes._replace(case_id=jnp.where(done, -1, lanes.case_id),
                                   pending=jnp.zeros_like(done))
            return lanes, out, n_out

        def refill(lanes, ptr):
            idle = lanes.case_id < 0
            pos = ptr + jnp.cumsum(idle).astype(jnp.int32) - 1
            take = idle & (pos < n_valid)
            posc = jnp.clip(pos, 0, C - 1)
            values = {k: v[posc] for k, v in queue_values.items()}
            fresh = self._init_lanes(values, t1, base, aero)
            fresh = lanes._replace(case_id=queue_ids[posc], values=values,
                                   status=jnp.zeros(L, jnp.int32),
                                   steps=jnp.zeros(L, jnp.int32), **fresh)

            def sel(a, b):
                return jnp.where(take.reshape((L,) + (1,) * (a.ndim - 1)), a, b)

            lanes = jax.tree.map(sel, fresh, lanes)
            return lanes, ptr + jnp.sum(take).astype(jnp.int32)

        step_all = jax.vmap(self._step_lane, in_axes=(0, None, None, None, None))

        def body(carry):
            # Refill the idle lanes, a burst of plain steps (no conditional in the hot loop),
            # then collect the lanes that finished: a finished lane waits at most one burst
            # for its next case, and no lane is left pending when the loop ends, so the
            # program holds one copy of the refill and one of the collection.
            lanes, ptr, out, n_out = carry
            lanes, ptr = refill(lanes, ptr)
            lanes = jax.lax.fori_loop(
                0, self.burst, lambda _, l: step_all(l, t1, max_steps, base, aero), lanes)
            lanes, out, n_out = collect(lanes, out, n_out)
            return lanes, ptr, out, n_out

        def cond(carry):
            lanes, ptr, out, n_out = carry
            running = jnp.any((lanes.case_id >= 0) & ~lanes.pending)
            return (ptr < n_valid) | (drain & running)

        carry = (lanes, jnp.zeros((), jnp.int32), out, jnp.zeros((), jnp.int32))
        lanes, _, out, _ = jax.lax.while_loop(cond, body, carry)
        return lanes, out

    def empty_lanes(self) -> _Lanes:
        """An idle pool for every device (leading axis: devices x lanes), built on the host:
        idle lanes are never stepped, so only their shapes matter (a unit quaternion keeps
        their masked arithmetic finite)."""
        n = self.mesh.devices.size * self.lanes
        if self._empty is None:
            # The shapes of a refill, traced as in the pool program (per device, under
            # shard_map) so that the pool reuses this trace.
            values = {k: jax.ShapeDtypeStruct((n,), self.dtype) for k in self.names}
            t1 = jax.ShapeDtypeStruct((), self.dtype)
            init = jax.shard_map(self._init_lanes, mesh=self.mesh,
                                 in_specs=(P("cases"), P(), P(), P()), out_specs=P("cases"),
                                 check_vma=False)
            self._empty = jax.eval_shape(init, values, t1, self.system,
                                         jax.eval_shape(system_aero_pieces, self.system))
        fresh = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), self._empty)
        fresh["y"][:, 6] = 1.0
        lanes = _Lanes(case_id=np.full(n, -1, np.int32), pending=np.zeros(n, bool),
                       status=np.zeros(n, np.int32),
                       values={k: np.zeros(n, self.dtype) for k in self.names},
                       steps=np.zeros(n, np.int32), **fresh)
        return jax.device_put(lanes, NamedSharding(self.mesh, P("cases")))

    def call(self, lanes, queue_ids, queue_values, drain: bool, t1, max_steps, system):
        if self._call is None:
            fn = jax.shard_map(self._pool, mesh=self.mesh,
                               in_specs=(P("cases"), P("cases"), P("cases"), P(), P(), P(),
                                         P()),
                               out_specs=(P("cases"), P("cases")), check_vma=False)
            self._call = _jit_with_options(fn, donate_argnums=(0,))
        return self._call(lanes, queue_ids, queue_values, jnp.asarray(drain),
                          jnp.asarray(t1, self.dtype), jnp.asarray(max_steps, jnp.int32),
                          system)


#: XLA CPU options for the pool program: the classic loop emitters compile this program of
#: many small elementwise kernels about a quarter faster than the fusion emitters, with the
#: same run time. Options this XLA does not know are dropped (see _jit_with_options).
_POOL_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


class _jit_with_options:
    """``jax.jit`` compiled with :data:`_POOL_COMPILER_OPTIONS` on the CPU, falling back to
    the default options where this jaxlib rejects them; one executable per input
    signature (shapes, dtypes, shardings)."""

    def __init__(self, fn, donate_argnums=()):
        self.jitted = jax.jit(fn, donate_argnums=donate_argnums)
        self.compiled = {}

    def __call__(self, *args):
        leaves, tree = jax.tree.flatten(args)
        key = (tree, tuple((np.shape(x), str(getattr(x, "dtype", np.asarray(x).dtype)),
                            getattr(x, "sharding", None)) for x in leaves))
        exe = self.compiled.get(key)
        if exe is None:
            lowered = self.jitted.lower(*args)
            exe = None
            if jax.default_backend() == "cpu":
                try:
                    exe = lowered.compile(compiler_options=_POOL_COMPILER_OPTIONS)
                except Exception:  # an XLA without these options: compile as usual
                    exe = None
            if exe is None:
                exe = lowered.compile()
            self.compiled[key] = exe
        return exe(*args)


# -- public entry point ------------------------------------------------------------------


def sweep(system: System, cases: Mapping, *, theta0_deg: float = 30.0, t1: float = 60.0,
          rtol: float = 1e-6, atol: float = 1e-8, solver="tsit5", max_steps: int = 100_000,
          method: str = "lanes", lanes: int | None = None, chunk_size: int | None = None,
          devices=None, dt0: float = 0.01, dt: float = 0.01,
          on_chunk: Callable[[dict], None] | None = None, progress: bool = False,
          client=None, pcoeff: float = 0.4, icoeff: float = 0.3) -> dict:
    """Large-disturbance metrics (docs/model.md section 9) of many parameter cases.

    Args:
        system: the base system; every case starts from it.
        cases: name -> 1-D array, all of one length N. Names: ``mu11 mu33 mu55 mu15 mu66 D0
            Cmq z_cp rho g``, per body ``<body>_mass``, ``<body>_z``, ``<body>_Ixx``,
            ``<body>_Izz`` (e.g. ``store_mass``), and ``theta0_deg`` (alias ``theta0``).
        theta0_deg: release pitch (deg) of cases that do not set their own.
        t1: end of each record, s.  rtol, atol: PID controller tolerances.
        pcoeff, icoeff: the PID controller's proportional and integral gains. Default: a PI
            controller (``0.4, 0.3``); on random (mu11, mu33) cases of this model it takes
            ~7 % fewer steps than diffrax's I controller (``0, 1``) at rtol 1e-6, with smaller
            median errors of the metrics (``benchmarks/README.md``).
        solver: explicit Runge-Kutta solver name or instance (default Tsit5).
        max_steps: per case; a case that needs more gets status ``max_steps_reached``.
        method: ``"lanes"`` (the fast engine) or ``"vmap"`` (the plain reference).
        lanes: lanes per device (default: 128 per device, fewer for small sweeps; on two
            CPU cores 64-128 lanes ran about 10 % faster than 256, their state staying in
            cache).
        chunk_size: cases handed to the engine per call (default: 16 lanes' worth over all
            devices); bounds memory and sets the granularity of ``on_chunk``.
        devices: the devices to shard over (default: all local devices).
        dt0: first step of every case, s.  dt: sample spacing of the ``vmap`` method, s.
        on_chunk: called after every engine call with ``{"index": case indices, <output>:
            values}`` for the cases finished by that call (used by the command line to write
            results as they come).
        progress: show a progress bar (tqdm when installed) with cases/s and ETA.
        client: a ``dask.distributed.Client``: run the chunks as Dask tasks on its cluster
            (:mod:`paradyn_jax.distributed`; needs the ``cluster`` extra).

    Returns:
        dict of NumPy arrays (N,): ``damping_ratio``, ``period_s``, ``amplitude_deg``,
        ``class`` (names from :data:`paradyn_jax.CLASSES`), ``status`` (names from
        :data:`STATUSES`), ``steps``, ``cycles``, ``final_alpha_deg``, ``descent_speed``.
    """
    values, n = _case_arrays(system, cases)
    valid = case_validity(system, values, n)
    # Invalid cases are computed with the base values and then marked.
    base_cfg = to_config(system)
    validate_config(base_cfg)
    if "theta0_deg" not in values:
        values["theta0_deg"] = np.full(n, float(theta0_deg))
    base_values = {k: _base_value(system, k, theta0_deg) for k in values}
    safe = {k: np.where(valid, v, base_values[k]) for k, v in values.items()}
    result = {k: np.full(n, np.nan) for k in ("damping_ratio", "period_s", "amplitude_deg",
                                              "final_alpha_deg", "descent_speed")}
    result["cycles"] = np.zeros(n, np.int64)
    result["steps"] = np.zeros(n, np.int64)
    result["class"] = np.full(n, DIVERGENT, np.int64)
    result["status"] = np.full(n, INVALID, np.int64)

    bar = _progress(n, progress)

    def deliver(idx, chunk):
        for k in result:
            result[k][idx] = chunk[k]
        chunk_out = {k: chunk[k] for k in chunk}
        chunk_out["index"] = idx
        bad = ~valid[idx]
        if bad.any():
            for k in ("damping_ratio", "period_s", "amplitude_deg", "final_alpha_deg",
                      "descent_speed"):
                result[k][idx[bad]] = np.nan
            result["class"][idx[bad]] = DIVERGENT
            result["status"][idx[bad]] = INVALID
            result["steps"][idx[bad]] = 0
            result["cycles"][idx[bad]] = 0
            for k in result:
                chunk_out[k] = result[k][idx]
        if on_chunk is not None:
            on_chunk(_named(chunk_out))
        bar.update(len(idx))

    try:
        if client is not None:
            from .distributed import run_on_cluster
            run_on_cluster(client, system, safe, n, deliver, t1=t1, rtol=rtol, atol=atol,
                           solver=solver, max_steps=max_steps, method=method, lanes=lanes,
                           chunk_size=chunk_size, dt0=dt0, dt=dt, theta0_deg=theta0_deg,
                           pcoeff=pcoeff, icoeff=icoeff)
        elif method == "lanes":
            _run_lanes(system, safe, n, deliver, t1=t1, rtol=rtol, atol=atol, solver=solver,
                       max_steps=max_steps, lanes=lanes, chunk_size=chunk_size, devices=devices,
                       dt0=dt0, theta0_deg=theta0_deg, pcoeff=pcoeff, icoeff=icoeff)
        elif method == "vmap":
            _run_vmap(system, safe, n, deliver, t1=t1, rtol=rtol, atol=atol, solver=solver,
                      max_steps=max_steps, chunk_size=chunk_size, dt=dt, pcoeff=pcoeff,
                      icoeff=icoeff)
        else:
            raise ValueError(f"method: must be 'lanes' or 'vmap', got {method!r}")
    finally:
        bar.close()
    return _named(result)


def _named(res: dict) -> dict:
    out = dict(res)
    if "class" in out:
        out["class"] = np.asarray(CLASSES, dtype=object)[np.asarray(out["class"], int)]
    if "status" in out:
        out["status"] = np.asarray(STATUSES, dtype=object)[np.asarray(out["status"], int)]
    return out


def _base_value(system: System, name: str, theta0_deg: float) -> float:
    if name == "theta0_deg":
        return float(theta0_deg)
    if hasattr(system, name) and name in replaceable_names(system):
        return float(np.asarray(getattr(system, name)))
    body, _, quantity = name.rpartition("_")
    i = system.body_names.index(body)
    return float(np.asarray(getattr(system, f"body_{quantity}"))[i])


def _mesh(devices) -> Mesh:
    devices = list(jax.local_devices() if devices is None else devices)
    return Mesh(np.array(devices), ("cases",))


_ENGINES: dict = {}


def _engine(system, names, mesh, **settings) -> _Engine:
    """Engines are cached so that sweeps of one structure compile once: the base system's
    values, ``t1`` and ``max_steps`` are arguments of the compiled program, not constants."""
    key = (jax.tree.structure(system), tuple((np.shape(x), np.asarray(x).dtype.str)
                                             for x in jax.tree.leaves(system)),
           names, tuple(mesh.devices.flat), tuple(sorted(settings.items(), key=str)))
    if key not in _ENGINES:
        _ENGINES[key] = _Engine(system, names, mesh=mesh, **settings)
    return _ENGINES[key]


def _run_lanes(system, values, n, deliver, *, t1, rtol, atol, solver, max_steps, lanes,
               chunk_size, devices, dt0, theta0_deg, pcoeff, icoeff):
    mesh = _mesh(devices)
    n_dev = mesh.devices.size
    if lanes is None:
        lanes = int(min(128, max(8, 2 ** math.ceil(math.log2(max(1, n / n_dev / 8))))))
    if chunk_size is None:
        chunk_size = 16 * lanes * n_dev
    # The queue of every call has the same shape (the last chunk is padded), so one compiled
    # program serves every chunk of every sweep with these lanes and chunk size.
    per_dev = max(1, math.ceil(chunk_size / n_dev))
    names = tuple(sorted(values))
    eng = _engine(system, names, mesh, rtol=rtol, atol=atol, solver=solver, lanes=lanes,
                  dt0=dt0, theta0_deg=theta0_deg, pcoeff=float(pcoeff), icoeff=float(icoeff))
    dtype = eng.dtype
    state = eng.empty_lanes()
    sharding = NamedSharding(mesh, P("cases"))
    starts = list(range(0, n, per_dev * n_dev))
    for i, start in enumerate(starts):
        stop = min(n, start + per_dev * n_dev)
        ids = np.full(per_dev * n_dev, -1, np.int32)
        ids[: stop - start] = np.arange(start, stop, dtype=np.int32)
        # Deal cases round-robin so every device gets a similar mix.
        order = np.arange(per_dev * n_dev).reshape(per_dev, n_dev).T.reshape(-1)
        ids = ids[order]
        idx = np.clip(ids, 0, n - 1)
        qv = {k: jnp.asarray(values[k][idx], dtype) for k in names}
        qids = jax.device_put(jnp.asarray(ids), sharding)
        qv = jax.device_put(qv, sharding)
        last = i == len(starts) - 1
        state, out = eng.call(state, qids, qv, last, t1, max_steps, system)
        _deliver_out(out, deliver)
    if not starts:
        return


def _deliver_out(out, deliver):
    out = jax.device_get(out)
    ids = np.asarray(out["case_id"])
    keep = ids >= 0
    if not keep.any():
        return
    chunk = {k: np.asarray(v)[keep] for k, v in out.items() if k != "case_id"}
    chunk["class"] = chunk["class"].astype(np.int64)
    deliver(ids[keep].astype(np.int64), chunk)


def _run_vmap(system, values, n, deliver, *, t1, rtol, atol, solver, max_steps, chunk_size,
              dt, pcoeff, icoeff):
    chunk = int(chunk_size or 256)
    names = tuple(sorted(values))
    dtype = system.D0.dtype

    @jax.jit
    def run(vals):
        def one(v):
            s = _system_of(system, v)
            return assess_arrays(s, v["theta0_deg"], t1, dt=dt, rtol=rtol, atol=atol,
                                 solver=solver, max_steps=max_steps, pcoeff=pcoeff,
                                 icoeff=icoeff)
        return jax.vmap(one)(vals)

    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        idx = np.arange(start, stop)
        pad = np.concatenate([idx, np.full(chunk - len(idx), idx[-1])])
        out = jax.device_get(run({k: jnp.asarray(values[k][pad], dtype) for k in names}))
        m = {k: np.asarray(v)[: len(idx)] for k, v in out.items()}
        ok = np.isfinite(m["final_alpha_deg"])
        status = np.where(m["class"] == DIVERGENT, SOLVER_FAILED, SUCCESSFUL)
        # assess_arrays marks a failed solve as divergent; tell the two apart by max tilt.
        status = np.where((m["class"] == DIVERGENT) & (m["max_tilt_deg"] >= DIVERGENCE_TILT_DEG)
                          & ok, SUCCESSFUL, status)
        status = np.where((m["class"] == DIVERGENT) & (m["steps"] >= max_steps), MAX_STEPS,
                          status)
        m["status"] = status
        m["class"] = m["class"].astype(np.int64)
        deliver(idx, m)


class _NoBar:
    def update(self, k):
        pass

    def close(self):
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return _TextBar(total)
    return tqdm(total=total, unit="case", smoothing=0.1, dynamic_ncols=True)


class _TextBar:  # pragma: no cover - used without tqdm
    def __init__(self, total):
        import time
        self.total, self.done, self.t0, self.time = total, 0, time.perf_counter(), time

    def update(self, k):
        self.done += k
        el = self.time.perf_counter() - self.t0
        rate = self.done / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        print(f"{self.done}/{self.total} cases  {rate:.0f} cases/s  ETA {eta:.0f} s", flush=True)

    def close(self):
        pass
