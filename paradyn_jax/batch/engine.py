"""The lane engine: many sweep cases stepped at once, each at its own pace.

A pool of *lanes*. Each lane steps its own case with the solver's Butcher tableau (for FSAL
explicit methods such as Tsit5 the stages are written out, which XLA fuses far better than a
loop over stages; other solvers use their own diffrax step) and diffrax's PID step-size
controller with the adaptive-step rule of :mod:`paradyn_jax.runge_kutta` (the one the adjoint
uses too), feeds its accepted steps to the online tracker of :mod:`paradyn_jax.assessment`
(no trajectory is kept), and takes the next case from the queue as soon as its case
finishes.

Inside a burst of steps the state is held as rows of lanes, (13, L): the vector field
(:func:`paradyn_jax.eom.vector_field_rows`, the model's one writing) and the controller
(:func:`paradyn_jax.runge_kutta.control_step_lanes`) are elementwise across contiguous
lanes, and each case's vector-field constants are prepared once, at its refill. Per step
the tracker costs a few selects: the pitch signal (:func:`paradyn_jax.assessment.
pitch_signal`), the sign of its rate and one row of the burst's record; at the end of the
burst only the pieces that hold a turning point of theta go through the hysteresis and
cycle arithmetic, each lane's in their order (the same observations as step by step).
Plain ``vmap`` over ``diffeqsolve`` runs every case in lockstep until the slowest finishes
(the slowest case of a random (mu11, mu33) batch takes about 4x the mean number of steps);
lanes keep the hardware busy instead. Lanes carry over from one chunk of cases to the
next, so the pool drains once per sweep, not per chunk. In the drain, once at most half
of the lanes still run, each burst steps only those (moved to the front of the pool), a
quarter of the pool at a time (a second copy of the burst a quarter as wide,
:func:`narrow_width`, run once or twice, :data:`TAIL_CHUNKS`): the slowest cases no longer
cost a full-width step each. The batch is sharded over the given
devices (``jax.shard_map``): each device runs its own pool on its share of every chunk.
On the CPU the pool program's loops are compiled whole, each burst one kernel instead of
about 200 a step (:func:`pool_backend_options`, :mod:`paradyn_jax.batch.xla_backend`):
about twice as fast, with the same results bit for bit, for pools of at least 16 lanes.
Where the compilation cache is on, the pool's executable is kept in the program store
(:func:`paradyn_jax.exported.compiled_stored`), so a later process loads it (about 1 s)
instead of tracing, lowering and compiling it.

:func:`run_lanes` is the entry point of every executor that runs cases on this process's
devices (the local sweep, and each Dask task on its worker).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ..aero import descent_speed, system_aero_pieces
from ..assessment import (DIVERGENCE_TILT_DEG, angle_of_attack, pitch_signal,
                          rate_changes_sign, tracker_finalize, tracker_init,
                          tracker_turning_point)
from ..compiled import CPU_COMPILER_OPTIONS, jit
from ..eom import PreparedSystem, prepare_system, vector_field, vector_field_rows
from ..lane_math import arcsin
from ..runge_kutta import (control_step, control_step_lanes, end_clip_floor, explicit_step,
                           explicit_tableau, first_step, lanes_controller_supported)
from ..release import initial_state
from ..solver_config import SolverConfig
from ..system import System
from .cases import MAX_STEPS, SOLVER_FAILED, STOPPED_TUMBLING, SUCCESSFUL, system_of
from .xla_backend import (HOISTED_MIN_LANES, POOL_BACKEND_OPTIONS, backend_extra_options,
                          whole_loops_wanted)

#: Lanes per device: at most this many (with the bursts compiled as whole loops, 64 lanes
#: ran 6-13 % faster than 128 and 1.4x faster than 256 on two CPU cores, 8 % faster than
#: 32: their state stays in cache), at least 16: from 16 lanes on, the pool's bursts are
#: compiled as whole loops with the same results (:func:`pool_backend_options`).
MAX_LANES = 64
MIN_LANES = HOISTED_MIN_LANES
#: Cases per lane that the default lane count aims at (a lane's refill has a cost).
CASES_PER_LANE = 8
#: Attempted steps between refills of the idle lanes.
BURST = 16
#: The tail of a pool (queue empty, few lanes left) is stepped on a pool this many times
#: narrower (:func:`narrow_width`): the slowest cases take ~4x the mean number of steps.
NARROW = 4
#: Up to this many tail bursts in turn, each on the next W running lanes, before the pool
#: steps at its full width again (with W = L / 4: two bursts cost about 0.7 of one full one).
TAIL_CHUNKS = 2


def narrow_width(lanes: int) -> int | None:
    """The width of the pool's tail bursts: once at most this many of ``lanes`` lanes still
    run (the queue is empty), a burst steps only that many (:data:`NARROW` times fewer), the
    running lanes moved to the front; None where that would be under :data:`MIN_LANES`."""
    width = lanes // NARROW
    return width if width >= MIN_LANES else None


def default_lanes(cases_per_device: float) -> int:
    """The one lane-count rule: a power of two between :data:`MIN_LANES` and
    :data:`MAX_LANES`, about :data:`CASES_PER_LANE` cases per lane."""
    want = max(1.0, cases_per_device / CASES_PER_LANE)
    return int(min(MAX_LANES, max(MIN_LANES, 2 ** math.ceil(math.log2(want)))))


# -- the lane engine ---------------------------------------------------------------------


class _Lanes(NamedTuple):
    """The pool: every field has a leading lane axis (inside a burst of steps ``y`` and an
    explicit solver's FSAL stage ``solver_state`` are held transposed, (13, L))."""

    case_id: Array        # int32, -1 when idle
    pending: Array        # bool: finished, result not yet collected
    status: Array         # int32 status code once finished
    values: dict          # the case's swept values
    prepared: PreparedSystem  # the case's vector-field constants (aero: None, shared)
    t: Array
    tnext: Array
    y: Array              # (L, 13)
    sin_theta: Array      # pitch signal at y (assessment.pitch_signal)
    theta_dot: Array
    min_cos_tilt: Array   # smallest cos(tilt) seen (the largest tilt)
    t_mid: Array          # first time in the second half of the record, and z_D there
    z_mid: Array
    solver_state: object
    controller_state: object
    tracker: object       # the hysteresis and cycle sums (assessment.TrackerState)
    steps: Array


class _Turns(NamedTuple):
    """The steps of a burst, row ``i`` written by the burst's step ``i``: whether the pitch
    rate changed sign over the (accepted) step, (BURST, L), and the piece's ends
    ``(t_a, sin_a, thd_a, t_b, sin_b, thd_b)`` stacked, (6, BURST, L): one row write per
    step for all six (on the CPU each write is a kernel of its own)."""

    turn: Array
    ends: Array


#: cos(tilt) below which the tilt passed DIVERGENCE_TILT_DEG (arccos is decreasing).
_COS_DIVERGENCE = float(np.cos(DIVERGENCE_TILT_DEG * np.pi / 180))


class _Engine:
    """One compiled lane pool for a given base system, swept names and settings."""

    def __init__(self, system: System, names: tuple, *, config: SolverConfig, lanes,
                 theta0_deg, mesh):
        import diffrax

        self.system = system
        self.names = names
        self.lanes = int(lanes)
        self.dt0 = first_step(config.dt0)
        self.burst = BURST
        self.theta0_deg = float(theta0_deg)
        self.solver = config.solver
        # FSAL explicit tableaus (Tsit5, Dopri5, Dopri8) are stepped stage by stage
        # (paradyn_jax.runge_kutta); any other solver by its own diffrax step.
        self.tableau = explicit_tableau(self.solver)
        self.controller = config.stepsize_controller
        self.term = diffrax.ODETerm(vector_field)
        self.mesh = mesh
        # One jitted function for the batched lane initialisation: the idle pool's shapes
        # (empty_lanes) and the refill inside the pool program then share one trace.
        self._init_lanes = jit(jax.vmap(self._init_lane, in_axes=(0, None, None, None)))
        self._call = None
        self._empty = None
        self.dtype = system.D0.dtype

    # per-lane pieces (vmapped) ----------------------------------------------------------
    def _init_lane(self, values, t1, base, aero):
        system = system_of(base, values)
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
        sin_th, thd, cos_tilt = pitch_signal(y0)
        nan = jnp.full((), jnp.nan, self.dtype)
        return dict(prepared=dataclasses.replace(system, aero=None), t=t0,
                    tnext=jnp.minimum(tnext, t1), y=y0, sin_theta=sin_th, theta_dot=thd,
                    min_cos_tilt=cos_tilt, t_mid=nan, z_mid=nan, solver_state=sstate,
                    controller_state=cstate, tracker=tracker_init(t0, arcsin(sin_th)))

    def _step_lanes(self, i, lane: _Lanes, turns: _Turns, t1, t1_floor, max_steps, aero):
        """Step ``i`` of a burst: one attempted step of every lane (a no-op for an idle or
        finished lane), the state transposed ((13, L)): the stages, the controller, the
        pitch signal, and row ``i`` of ``turns`` (whether the step holds a turning point
        of theta, for the hysteresis at the end of the burst, :meth:`_flush_turns`). ``t1``
        (s), its clipping floor and ``max_steps`` are traced, so changing them does not
        recompile; ``aero``: the base's coefficient pieces, computed once per call."""
        p = lane.prepared
        active = (lane.case_id >= 0) & ~lane.pending
        t, tnext, y = lane.t, lane.tnext, lane.y
        error_order = self.solver.error_order(self.term)
        if self.tableau is not None:
            y1, y_err, fs = explicit_step(self.tableau,
                                          lambda ti, yi: vector_field_rows(yi, p, aero),
                                          t, y, lane.solver_state, tnext - t)
            sstate = fs[-1]
        else:
            def solver_step(t, tnext, y, p, state):
                system = dataclasses.replace(p, aero=aero)
                y1, y_err, _, state, _ = self.solver.step(self.term, t, tnext, y, system,
                                                          state, False)
                return y1, y_err, state

            y1, y_err, sstate = jax.vmap(solver_step, in_axes=(0, 0, 1, 0, 0),
                                         out_axes=(1, 1, 0))(t, tnext, y, p,
                                                             lane.solver_state)

        if lanes_controller_supported(self.controller):
            ctl = control_step_lanes(self.controller, error_order, t, tnext, y, y1, y_err,
                                     lane.controller_state, t1, t1_floor)
        else:
            def control(t, tnext, y, y1, y_err, cstate):
                return control_step(self.controller, error_order, None, t, tnext, y, y1,
                                    y_err, cstate, t1, t1_floor)

            ctl = jax.vmap(control, in_axes=(0, 0, 1, 1, 1, 0))(t, tnext, y, y1, y_err,
                                                                 lane.controller_state)
        keep = ctl.keep & active
        t_new, tn, cstate = jnp.where(keep, ctl.t, t), ctl.tnext, ctl.controller_state
        scale = jnp.maximum(1.0, jnp.abs(t1))
        # The tracker's share of the step: the pitch signal, the largest tilt, the middle
        # of the record, and the turning pieces written to the burst's buffer.
        sin1, thd1, cos1 = pitch_signal(y1)
        turn = keep & rate_changes_sign(lane.theta_dot, thd1)
        # Row i of the burst's record: one in-place row write per quantity.
        turns = _Turns(turns.turn.at[i].set(turn), turns.ends.at[:, i].set(
            jnp.stack([t, lane.sin_theta, lane.theta_dot, tnext, sin1, thd1])))
        min_cos = jnp.where(keep, jnp.minimum(lane.min_cos_tilt,
                                              jnp.where(jnp.isnan(cos1), -jnp.inf, cos1)),
                            lane.min_cos_tilt)
        mid = keep & (tnext >= 0.5 * t1) & jnp.isnan(lane.t_mid)
        steps = lane.steps + active.astype(lane.steps.dtype)
        done = keep & (t_new >= t1)
        tumbled = min_cos < _COS_DIVERGENCE
        too_many = steps >= max_steps
        stalled = (tn - t_new) < 1e-10 * scale
        status = jnp.where(done, SUCCESSFUL,
                           jnp.where(tumbled, STOPPED_TUMBLING,
                                     jnp.where(too_many, MAX_STEPS, SOLVER_FAILED)))
        finished = active & (done | tumbled | too_many | stalled)
        if self.tableau is not None:
            sstate = jnp.where(keep, sstate, lane.solver_state)
        else:
            sstate = jax.tree.map(lambda a, b: jnp.where(keep, a, b), sstate, lane.solver_state)
        lane = lane._replace(
            pending=lane.pending | finished,
            status=jnp.where(finished, status, lane.status),
            t=t_new, tnext=jnp.where(active, tn, tnext), y=jnp.where(keep, y1, y),
            sin_theta=jnp.where(keep, sin1, lane.sin_theta),
            theta_dot=jnp.where(keep, thd1, lane.theta_dot), min_cos_tilt=min_cos,
            t_mid=jnp.where(mid, tnext, lane.t_mid), z_mid=jnp.where(mid, y1[12], lane.z_mid),
            solver_state=sstate,
            controller_state=jax.tree.map(lambda a, b: jnp.where(active, a, b), cstate,
                                          lane.controller_state),
            steps=steps)
        return lane, turns

    def _blank_turns(self, width: int) -> _Turns:
        """A burst's empty record of its steps for ``width`` lanes."""
        return _Turns(jnp.zeros((self.burst, width), bool),
                      jnp.zeros((6, self.burst, width), self.dtype))

    @staticmethod
    def _flush_turns(tracker, turns: _Turns):
        """Feed each lane's turning pieces of the burst to its tracker, in their order: in
        round ``k`` every lane its ``k``-th piece, as many rounds as the busiest lane has
        pieces (a lane has one about every forty steps)."""
        observe = jax.vmap(tracker_turning_point)
        rank = jnp.cumsum(turns.turn, axis=0, dtype=jnp.int32)  # pieces up to each row
        n_turns = rank[-1]

        def body(k, tracker):
            row = jnp.argmax(turns.turn & (rank == k + 1), axis=0)[None]
            t_a, sin_a, thd_a, t_b, sin_b, thd_b = (
                jnp.take_along_axis(x, row, axis=0)[0] for x in turns.ends)
            return observe(tracker, t_a, arcsin(sin_a), thd_a, t_b, arcsin(sin_b),
                           thd_b, k < n_turns)

        return jax.lax.fori_loop(0, jnp.max(n_turns), body, tracker)

    def _result_lane(self, lane: _Lanes):
        ok = (lane.status == SUCCESSFUL) | (lane.status == STOPPED_TUMBLING)
        # The end of the record and the largest tilt, from the signal the steps tracked.
        c = lane.min_cos_tilt
        tracker = lane.tracker._replace(
            max_tilt=jnp.where(c == -jnp.inf, jnp.inf, jnp.arccos(jnp.clip(c, -1.0, 1.0))),
            t_mid=lane.t_mid, z_mid=lane.z_mid, t_last=lane.t,
            v_last=arcsin(lane.sin_theta), z_last=lane.y[12])
        m = tracker_finalize(tracker, angle_of_attack(lane.prepared, lane.y), ok)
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
        t1_floor = end_clip_floor(t1)
        n_valid = jnp.sum(queue_ids >= 0).astype(jnp.int32)
        out_n = C + L
        template = jax.eval_shape(lambda: self._result_lane(jax.tree.map(lambda x: x[0],
                                                                         lanes)))
        out = {k: jnp.zeros((out_n,) + v.shape, v.dtype) for k, v in template.items()}
        out["case_id"] = jnp.full((out_n,), -1, jnp.int32)

        def collect(lanes, out, n_out):
            res = jax.vmap(self._result_lane)(lanes)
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

        explicit = self.tableau is not None

        def transposed(lanes):
            # (L, 13) <-> (13, L): once per burst, so that every step is lane-contiguous.
            sstate = lanes.solver_state.T if explicit else lanes.solver_state
            return lanes._replace(y=lanes.y.T, solver_state=sstate)

        def burst(lanes):
            turns = self._blank_turns(lanes.case_id.shape[0])

            def step(i, c):
                return self._step_lanes(i, *c, t1, t1_floor, max_steps, aero)

            lanes, turns = jax.lax.fori_loop(0, self.burst, step, (transposed(lanes), turns))
            lanes = transposed(lanes)
            return lanes._replace(tracker=self._flush_turns(lanes.tracker, turns))

        W = narrow_width(L)

        def narrow_burst(lanes, n_running):
            # The queue's tail: at most TAIL_CHUNKS * W lanes still run. Move them to the
            # front (lanes are independent, results go out by case id) and step them W at a
            # time, one burst per W running lanes: about W / L of the full width's cost each.
            order = jnp.argsort(lanes.case_id < 0, stable=True)
            lanes = jax.tree.map(lambda x: x[order], lanes)

            def chunk(k, lanes):
                head = burst(jax.tree.map(
                    lambda x: jax.lax.dynamic_slice_in_dim(x, k * W, W), lanes))
                return jax.tree.map(
                    lambda x, h: jax.lax.dynamic_update_slice_in_dim(x, h, k * W, 0),
                    lanes, head)

            n_chunks = (n_running + W - 1) // W
            return jax.lax.fori_loop(0, n_chunks, chunk, lanes)

        def any_burst(lanes):
            if W is None:
                return burst(lanes)
            n_running = jnp.sum(lanes.case_id >= 0).astype(jnp.int32)
            return jax.lax.cond(n_running <= TAIL_CHUNKS * W, narrow_burst,
                                lambda lanes, n: burst(lanes), lanes, n_running)

        def body(carry):
            # Refill the idle lanes, a burst of plain steps (no conditional in the hot loop),
            # the burst's turning points to the trackers, then collect the lanes that
            # finished: a finished lane waits at most one burst for its next case, and no
            # lane is left pending when the loop ends, so the program holds one copy of the
            # refill and one of the collection.
            lanes, ptr, out, n_out = carry
            lanes, ptr = refill(lanes, ptr)
            lanes = any_burst(lanes)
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

    def _signature(self) -> str | None:
        """What the pool program bakes in beyond its inputs, for the program store
        (:func:`paradyn_jax.exported.compiled_stored`); None where a setting has no faithful
        ``repr`` (a user's function, say), so the program is not stored."""
        text = repr((self.names, self.lanes, self.burst, self.theta0_deg, self.dt0,
                     self.solver, self.controller, str(self.dtype),
                     pool_backend_options(self.lanes)))
        return None if "<" in text else text

    def _probe_args(self, lanes, queue_ids, queue_values, drain, t1, max_steps, system):
        """A small run of the pool program, for checking a stored copy against the
        compiled one: an idle pool, the first case of each device's queue, drained."""
        n_dev = self.mesh.devices.size
        ids = np.asarray(queue_ids).reshape(n_dev, -1).copy()
        ids[:, 1:] = -1
        ids = jax.device_put(ids.reshape(-1), queue_ids.sharding)
        return (self.empty_lanes(), ids, queue_values, jnp.asarray(True), t1, max_steps,
                system)

    def call(self, lanes, queue_ids, queue_values, drain: bool, t1, max_steps, system):
        if self._call is None:
            fn = jax.shard_map(self._pool, mesh=self.mesh,
                               in_specs=(P("cases"), P("cases"), P("cases"), P(), P(), P(),
                                         P()),
                               out_specs=(P("cases"), P("cases")), check_vma=False)
            self._call = _jit_with_options(fn, donate_argnums=(0,),
                                           store=("sweep-pool", self._signature(),
                                                  self._probe_args),
                                           devices=list(self.mesh.devices.flat),
                                           backend_options=pool_backend_options(self.lanes))
        return self._call(lanes, queue_ids, queue_values, jnp.asarray(drain),
                          jnp.asarray(t1, self.dtype), jnp.asarray(max_steps, jnp.int32),
                          system)


#: XLA CPU options for the pool program: the library's own (the classic loop emitters,
#: :data:`paradyn_jax.compiled.CPU_COMPILER_OPTIONS`, which compile this program of many
#: small elementwise kernels about a quarter faster than the fusion emitters, with the same
#: run time; the pool keeps them whatever ``PARADYN_LOOP_EMITTERS`` says); 512-bit vectors
#: (where the CPU has them; LLVM splits them elsewhere) step the rows of lanes about 10 %
#: faster than the default 256; LLVM at XLA's default level 3, held here so that a process
#: that compiles everything else for speed of compilation
#: (``--xla_backend_optimization_level=0``, as the test suite does) steps its sweeps with the
#: same code and the same rounding as every other process. Where this XLA rejects an option
#: the program is compiled with the defaults (see _jit_with_options).
_POOL_COMPILER_OPTIONS = {**CPU_COMPILER_OPTIONS,
                          "xla_cpu_prefer_vector_width": 512,
                          "xla_backend_optimization_level": 3}


def pool_backend_options(lanes: int) -> dict[str, str] | None:
    """The XLA backend options of a pool of ``lanes`` lanes a device: its bursts compiled as
    whole loops (:data:`paradyn_jax.batch.xla_backend.POOL_BACKEND_OPTIONS`, about twice as
    fast) where every burst, the narrow tail's included, is at least
    :data:`~paradyn_jax.batch.xla_backend.HOISTED_MIN_LANES` wide; None (kernel by kernel)
    for narrower pools, whose whole-loop code would round differently, and where
    ``PARADYN_WHOLE_LOOPS=0`` is set."""
    widths = [lanes] + ([narrow_width(lanes)] if narrow_width(lanes) else [])
    wide = min(widths) >= HOISTED_MIN_LANES
    return POOL_BACKEND_OPTIONS if wide and whole_loops_wanted() else None


class _jit_with_options:
    """``jax.jit`` compiled with :data:`_POOL_COMPILER_OPTIONS` on the CPU (and the XLA
    backend options ``backend_options``, :mod:`paradyn_jax.batch.xla_backend`), falling back
    to the default options where this jaxlib rejects them; one executable per input
    signature (shapes, dtypes, shardings).

    With ``store=(name, signature, probe)`` (and the compilation cache on) each executable
    is kept in the program store (:func:`paradyn_jax.exported.compiled_stored`), so a later
    process loads it instead of tracing, lowering and compiling: ``signature`` (a string, or
    None for never) names what the program bakes in, ``probe(*args)`` gives fresh inputs
    of a small run on which a stored copy must reproduce the compiled program bit for bit;
    ``devices``: the devices the program runs on."""

    def __init__(self, fn, donate_argnums=(), store=None, devices=None, backend_options=None):
        self.jitted = jax.jit(fn, donate_argnums=donate_argnums)
        self.compiled = {}
        self.store = store
        self.devices = devices
        self.backend_options = backend_options

    def __call__(self, *args):
        leaves, tree = jax.tree.flatten(args)
        key = (tree, tuple((np.shape(x), str(getattr(x, "dtype", np.asarray(x).dtype)),
                            getattr(x, "sharding", None)) for x in leaves))
        exe = self.compiled.get(key)
        if exe is None:
            def build(compile):
                lowered = self.jitted.lower(*args)
                if jax.default_backend() == "cpu":
                    try:
                        with backend_extra_options(self.backend_options):
                            return compile(lowered, compiler_options=_POOL_COMPILER_OPTIONS)
                    except Exception:  # an XLA without these options: compile as usual
                        pass
                return compile(lowered)

            if self.store is None or self.store[1] is None:
                exe = build(lambda lowered, **options: lowered.compile(**options))
            else:
                from ..exported import compiled_stored

                name, signature, probe = self.store
                exe = compiled_stored(name, signature, args, build, lambda: probe(*args),
                                      devices=self.devices)
            self.compiled[key] = exe
        return exe(*args)


# -- running cases on this process's devices ---------------------------------------------


def _mesh(devices) -> Mesh:
    devices = list(jax.local_devices() if devices is None else devices)
    return Mesh(np.array(devices), ("cases",))


#: Engines by structure and settings. Not eqx.filter_jit: the pool program is compiled with
#: its own XLA options (_jit_with_options), which filter_jit cannot pass.
_ENGINES: dict = {}


def _engine(system, names, mesh, *, config: SolverConfig, lanes, theta0_deg) -> _Engine:
    """Engines are cached so that sweeps of one structure compile once: the base system's
    values, ``t1`` and ``max_steps`` are arguments of the compiled program, not constants;
    the configuration's solver, controller (tolerances, gains) and first step are part of
    the program."""
    settings = (config.solver, config.stepsize_controller, config.dt0)
    key = (jax.tree.structure(system), tuple((np.shape(x), np.asarray(x).dtype.str)
                                             for x in jax.tree.leaves(system)),
           names, tuple(mesh.devices.flat), settings, int(lanes), float(theta0_deg))
    if key not in _ENGINES:
        _ENGINES[key] = _Engine(system, names, mesh=mesh, config=config, lanes=lanes,
                                theta0_deg=theta0_deg)
    return _ENGINES[key]


def engine_count() -> int:
    """How many engines (compiled lane pools) this process holds."""
    return len(_ENGINES)


def pool_program_count() -> int:
    """How many pool executables this process's engines hold, compiled here or loaded from
    the program store (one per engine and queue shape)."""
    return sum(len(e._call.compiled) for e in _ENGINES.values() if e._call is not None)


def run_lanes(system: System, values: dict, n: int, deliver: Callable, *, t1: float,
              config: SolverConfig, theta0_deg: float, lanes: int | None = None,
              chunk_size: int | None = None, devices=None) -> None:
    """Run ``n`` cases on the lane engine of this process's ``devices`` (default all local
    devices), calling ``deliver(idx, chunk)`` as cases finish.

    Args:
        system: the base system; ``values``: name -> (n,) float64 case values (physical
            cases only; ``theta0_deg`` included).
        deliver: ``deliver(idx, chunk)`` with ``idx`` (int64 case indices) and ``chunk``
            (output name -> array; ``class`` and ``status`` as integer codes).
        t1: end of each record, s; ``config``: the solve (``max_steps`` per case).
        lanes: lanes per device (default :func:`default_lanes`); ``chunk_size``: cases per
            engine call (default ``BURST`` lanes' worth over all devices).
    """
    mesh = _mesh(devices)
    n_dev = mesh.devices.size
    if devices is None:
        _warn_if_cores_idle(n_dev)
    if lanes is None:
        lanes = default_lanes(n / n_dev)
    if chunk_size is None:
        chunk_size = BURST * lanes * n_dev
    # The queue of every call has the same shape (the last chunk is padded), so one compiled
    # program serves every chunk of every sweep with these lanes and chunk size.
    per_dev = max(1, math.ceil(chunk_size / n_dev))
    names = tuple(sorted(values))
    max_steps = config.max_steps
    eng = _engine(system, names, mesh, config=config, lanes=lanes, theta0_deg=theta0_deg)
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


_WARNED: list = []


def _warn_if_cores_idle(n_dev: int) -> None:
    """Say once, clearly, when a sweep on the CPU runs on fewer devices than the process
    has cores (the rule of :mod:`paradyn_jax.devices` could not be applied)."""
    from .. import devices as device_rule

    if _WARNED or jax.default_backend() != "cpu" or device_rule._in_dask_worker():
        return
    cores = device_rule.available_cores()
    if n_dev < cores:
        import warnings

        _WARNED.append(True)
        warnings.warn(
            f"sweep: running on {n_dev} of this process's {cores} cores "
            f"({device_rule.status()['reason']}); import paradyn_jax before creating JAX "
            f"arrays, or set jax.config.update('jax_num_cpu_devices', {cores}) first",
            RuntimeWarning, stacklevel=4)


def _deliver_out(out, deliver):
    out = jax.device_get(out)
    ids = np.asarray(out["case_id"])
    keep = ids >= 0
    if not keep.any():
        return
    chunk = {k: np.asarray(v)[keep] for k, v in out.items() if k != "case_id"}
    chunk["class"] = chunk["class"].astype(np.int64)
    deliver(ids[keep].astype(np.int64), chunk)
