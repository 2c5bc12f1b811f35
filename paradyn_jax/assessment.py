"""The large-disturbance assessment of docs/model.md section 9 (the paper's Table 1 procedure).

The metric is an *online tracker*: a small fixed-size state updated once per piece of the
record of the pitch angle theta(t). :func:`assess` feeds it the saved samples of one trajectory
with ``lax.scan``; the sweep engine feeds it inside its integration loop, so no trajectory is
kept. Everything is jittable, vmappable and differentiable with respect to the samples.

Procedure:

1. Alternating extrema of theta whose swing exceeds :data:`EXTREMUM_SWING_DEG` (hysteresis: a
   running maximum is confirmed once theta has fallen that far below it, and vice versa). The
   release point counts: the body starts at rest, so theta(0) is a turning point.
2. Half-amplitudes ``a_k = |theta_{k+1} - theta_k| / 2``; per cycle the log decrement
   ``delta_k = ln(a_k / a_{k+2})``, damping ratio ``xi_k = delta_k / sqrt(4 pi^2 + delta_k^2)``
   and period ``t_{k+2} - t_k``. A cycle is *resolved* when ``a_{k+2}`` is at least
   :data:`RESOLVED_AMPLITUDE_DEG`; the mean damping ratio and period are means over the
   resolved cycles.

The record is fed in pieces (uniform samples for :func:`assess`, solver steps for the sweep):
the turning point inside a piece is located on the cubic Hermite interpolant of theta and
its rate, so the extremum values and times are accurate to the integration and move smoothly
with the parameters. Between two turning points theta is monotone, so the hysteresis needs
to see only the turning points and the end of the record: the running extremum is always a
turning point, and the lowest (highest) point after a maximum (minimum) is the next turning
point or the end. Each piece therefore costs one observation, not two.

3. Classification (first rule that applies):

   - ``divergent``: the tilt passed :data:`DIVERGENCE_TILT_DEG`, the solver failed, or the last
     resolved cycles grow (mean xi of the last two below ``-STEADY_XI``) while the motion has
     not settled;
   - ``limit_cycle``: the motion has not settled and the last two resolved cycles neither grow
     nor decay (``|xi| < STEADY_XI``); the amplitude is the final half-amplitude;
   - ``convergent``: at least one resolved cycle, and the cycles decay (or the motion settled);
   - ``critically_damped`` / ``steady_glide``: no resolved cycle; the motion settles at a final
     angle of attack below / above :data:`GLIDE_ALPHA_DEG`.

   *Settled* means no extremum in the last :data:`SETTLE_WINDOW_S` seconds, or a last
   half-amplitude below :data:`RESOLVED_AMPLITUDE_DEG`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .compiled import filter_jit

#: Swing (deg) theta must make back from a running extremum to confirm it; well above the
#: numerical noise of a converged solve at rtol 1e-6, well below any cycle worth measuring.
EXTREMUM_SWING_DEG = 0.05
#: Smallest later half-amplitude (deg) of a cycle that enters the means: smaller cycles are
#: dominated by the settling of the mean attitude, not by the oscillation.
RESOLVED_AMPLITUDE_DEG = 0.25
#: |xi| below this over the last two resolved cycles: the oscillation neither grows nor decays.
STEADY_XI = 0.01
#: No extremum for this long (s) at the end of the record: the motion has settled.
SETTLE_WINDOW_S = 10.0
#: Final angle of attack (deg) that separates a glide from vertical descent.
GLIDE_ALPHA_DEG = 3.0
#: Tilt of the axis from the vertical (deg) that counts as divergence (tumbling).
DIVERGENCE_TILT_DEG = 90.0

#: The run classes of docs/model.md section 9, by code (the ``class`` output holds names).
CLASSES = ("convergent", "critically_damped", "limit_cycle", "steady_glide", "divergent")
CONVERGENT, CRITICALLY_DAMPED, LIMIT_CYCLE, STEADY_GLIDE, DIVERGENT = range(5)

_DEG = np.pi / 180.0


class TrackerState(NamedTuple):
    """State of the online assessment (fixed-shape arrays; rad, s, m)."""

    direction: Array         # +1 looking for a maximum, -1 a minimum, 0 not yet known
    hi_t: Array              # running maximum: time and value
    hi_v: Array
    lo_t: Array              # running minimum
    lo_v: Array
    ext_t: Array             # (4,) times of the last four confirmed extrema (newest last)
    ext_v: Array             # (4,) their values
    n_ext: Array             # extrema confirmed
    xi_sum: Array            # sum of xi over resolved cycles
    period_sum: Array        # sum of periods over resolved cycles
    n_cycles: Array          # resolved cycles
    last_xi: Array           # (2,) xi of the last two resolved cycles (newest last)
    last_amplitude: Array    # newest half-amplitude, rad
    max_tilt: Array          # largest tilt seen, rad
    t_mid: Array             # first time in the second half of the record
    z_mid: Array             # z_D there, m
    t_last: Array            # newest time seen
    v_last: Array            # theta there (observed by tracker_finalize)
    z_last: Array            # z_D there


def tracker_init(t0, theta0, z0=0.0) -> TrackerState:
    """A tracker at the release: ``theta0`` (rad) at ``t0`` is a turning point (the body
    starts at rest)."""
    theta0 = jnp.asarray(theta0)
    dtype = jnp.result_type(theta0, float)
    t0 = jnp.asarray(t0, dtype)
    theta0 = theta0.astype(dtype)
    zero = jnp.zeros((), dtype)
    return TrackerState(direction=jnp.zeros((), jnp.int32), hi_t=t0, hi_v=theta0, lo_t=t0,
                        lo_v=theta0, ext_t=jnp.zeros(4, dtype), ext_v=jnp.zeros(4, dtype),
                        n_ext=jnp.zeros((), jnp.int32), xi_sum=zero, period_sum=zero,
                        n_cycles=jnp.zeros((), jnp.int32), last_xi=jnp.zeros(2, dtype),
                        last_amplitude=zero, max_tilt=jnp.abs(theta0) * 0,
                        t_mid=jnp.full((), jnp.nan, dtype), z_mid=jnp.full((), jnp.nan, dtype),
                        t_last=t0, v_last=theta0, z_last=jnp.asarray(z0, dtype))


def _observe(s: TrackerState, t, v, valid) -> TrackerState:
    """Hysteresis on one observed point ``(t, v)`` of theta (a turning point or the end of
    the record); ``valid`` False leaves the state unchanged."""
    swing = EXTREMUM_SWING_DEG * _DEG
    hi_better = valid & (s.direction >= 0) & (v > s.hi_v)
    lo_better = valid & (s.direction <= 0) & (v < s.lo_v)
    hi_t, hi_v = jnp.where(hi_better, t, s.hi_t), jnp.where(hi_better, v, s.hi_v)
    lo_t, lo_v = jnp.where(lo_better, t, s.lo_t), jnp.where(lo_better, v, s.lo_v)
    confirm_hi = valid & (s.direction >= 0) & (v < hi_v - swing)
    confirm_lo = valid & (s.direction <= 0) & (v > lo_v + swing) & ~confirm_hi
    confirm = confirm_hi | confirm_lo
    t_e = jnp.where(confirm_hi, hi_t, lo_t)
    v_e = jnp.where(confirm_hi, hi_v, lo_v)
    # Computed once and stored: otherwise XLA recomputes these flags inside the update of
    # every field of the state (measured: twice the cost of the whole update).
    (hi_t, hi_v, lo_t, lo_v, confirm_hi, confirm_lo, confirm, t_e, v_e) = \
        jax.lax.optimization_barrier((hi_t, hi_v, lo_t, lo_v, confirm_hi, confirm_lo, confirm,
                                      t_e, v_e))
    # After a confirmed maximum, hunt a minimum from this point on (and vice versa).
    lo_t, lo_v = jnp.where(confirm_hi, t, lo_t), jnp.where(confirm_hi, v, lo_v)
    hi_t, hi_v = jnp.where(confirm_lo, t, hi_t), jnp.where(confirm_lo, v, hi_v)
    direction = jnp.where(confirm_hi, -1, jnp.where(confirm_lo, 1, s.direction))

    ext_t = jnp.where(confirm, jnp.concatenate([s.ext_t[1:], t_e[None]]), s.ext_t)
    ext_v = jnp.where(confirm, jnp.concatenate([s.ext_v[1:], v_e[None]]), s.ext_v)
    n_ext = s.n_ext + confirm.astype(s.n_ext.dtype)
    amplitude = 0.5 * jnp.abs(ext_v[3] - ext_v[2])
    last_amplitude = jnp.where(confirm & (n_ext >= 2), amplitude, s.last_amplitude)
    # A cycle closes with every extremum from the fourth on: a_k from the oldest pair,
    # a_{k+2} from the newest, the period between the two extrema of the same sense.
    a_k = 0.5 * jnp.abs(ext_v[1] - ext_v[0])
    resolved = confirm & (n_ext >= 4) & (amplitude >= RESOLVED_AMPLITUDE_DEG * _DEG)
    ratio = jnp.where(resolved, a_k / jnp.where(resolved, amplitude, 1.0), 1.0)
    delta = jnp.log(ratio)
    xi = delta / jnp.sqrt(4 * jnp.pi**2 + delta**2)
    period = ext_t[2] - ext_t[0]
    return s._replace(
        direction=direction, hi_t=hi_t, hi_v=hi_v, lo_t=lo_t, lo_v=lo_v,
        ext_t=ext_t, ext_v=ext_v, n_ext=n_ext,
        xi_sum=s.xi_sum + jnp.where(resolved, xi, 0.0),
        period_sum=s.period_sum + jnp.where(resolved, period, 0.0),
        n_cycles=s.n_cycles + resolved.astype(s.n_cycles.dtype),
        last_xi=jnp.where(resolved, jnp.stack([s.last_xi[1], xi]), s.last_xi),
        last_amplitude=last_amplitude)


def segment_extremum(t_a, th_a, thd_a, t_b, th_b, thd_b):
    """The turning point of theta inside ``[t_a, t_b]`` from the cubic Hermite interpolant of
    its values and rates at both ends.

    Returns ``(t_e, theta_e, kind)``: ``kind`` +1 for a maximum (rate from > 0 to <= 0),
    -1 for a minimum, 0 for none (then ``t_e, theta_e`` are meaningless but finite)."""
    h = t_b - t_a
    c1 = h * thd_a
    c2 = 3 * (th_b - th_a) - 2 * h * thd_a - h * thd_b
    c3 = 2 * (th_a - th_b) + h * thd_a + h * thd_b
    kind = jnp.where((thd_a > 0) & (thd_b <= 0), 1, jnp.where((thd_a < 0) & (thd_b >= 0), -1, 0))
    # Root of c1 + 2 c2 s + 3 c3 s^2 in [0, 1], in the cancellation-free form.
    disc = jnp.maximum(c2**2 - 3 * c3 * c1, 0.0)
    qq = -(c2 + jnp.where(c2 >= 0, 1.0, -1.0) * jnp.sqrt(disc + 1e-300))
    r2 = c1 / jnp.where(qq == 0, 1.0, qq)
    r1 = qq / jnp.where(c3 == 0, 1.0, 3 * c3)
    in2 = (r2 >= 0) & (r2 <= 1)
    sr = jnp.clip(jnp.where(in2, r2, r1), 0.0, 1.0)
    sr = jnp.where(kind != 0, sr, 1.0)
    theta_e = th_a + sr * (c1 + sr * (c2 + sr * c3))
    return t_a + sr * h, theta_e, kind


def tracker_turning_point(s: TrackerState, t_a, th_a, thd_a, t_b, th_b, thd_b,
                          valid) -> TrackerState:
    """The hysteresis and cycle arithmetic of one piece ``[t_a, t_b]`` (s) of the record
    with pitch ``th`` (rad) and rate ``thd`` (rad/s) at both ends: its turning point, if
    any, is observed (steps 1-2 of the procedure). ``valid`` False leaves the state
    unchanged. The sweep engine calls this only for the pieces whose rate changes sign
    (:func:`rate_changes_sign`), buffered over a burst of steps, in their order."""
    t_e, v_e, kind = segment_extremum(t_a, th_a, thd_a, t_b, th_b, thd_b)
    return _observe(s, t_e, v_e, valid & (kind != 0))


def rate_changes_sign(thd_a, thd_b):
    """Whether a piece with pitch rates ``thd_a``, ``thd_b`` (rad/s) at its ends holds a
    turning point (:func:`segment_extremum`'s ``kind != 0``): two comparisons a lane."""
    return ((thd_a > 0) & (thd_b <= 0)) | ((thd_a < 0) & (thd_b >= 0))


def tracker_segment(s: TrackerState, t_a, th_a, thd_a, t_b, th_b, thd_b, tilt_b, z_b,
                    t1) -> TrackerState:
    """Feed one piece of the record: pitch ``th`` (rad) and its rate ``thd`` (rad/s) at both
    ends of ``[t_a, t_b]`` (s), and the tilt (rad) and ``z_D`` (m) at its end. ``t1`` is the
    end of the record (s). Pieces may be solver steps or uniform samples."""
    s = tracker_turning_point(s, t_a, th_a, thd_a, t_b, th_b, thd_b, jnp.asarray(True))
    in_second_half = (t_b >= 0.5 * t1) & jnp.isnan(s.t_mid)
    return s._replace(
        max_tilt=jnp.maximum(s.max_tilt, jnp.where(jnp.isfinite(tilt_b), tilt_b, jnp.inf)),
        t_mid=jnp.where(in_second_half, t_b, s.t_mid),
        z_mid=jnp.where(in_second_half, z_b, s.z_mid), t_last=t_b, v_last=th_b, z_last=z_b)


def pitch_rate(y: Array) -> Array:
    """``theta_dot = q cos(phi) - r sin(phi)`` (3-2-1 kinematics), rad/s, of states (..., 13)."""
    from .kinematics import euler_angles

    phi = euler_angles(y[..., 6:10])[..., 2]
    return y[..., 4] * jnp.cos(phi) - y[..., 5] * jnp.sin(phi)


def pitch_terms(y: Array) -> tuple[Array, Array, Array]:
    """``(theta, theta_dot, tilt)`` of a state (13,) in one pass: the pitch angle (rad), its
    rate ``q cos(phi) - r sin(phi)`` (rad/s) and the tilt of the axis (rad). The same values
    as :func:`paradyn_jax.kinematics.pitch`, :func:`pitch_rate` and
    :func:`paradyn_jax.kinematics.tilt`, with ``cos(phi)`` and ``sin(phi)`` taken from the
    quaternion directly instead of through ``phi = atan2(a, b)``."""
    q = y[6:10]
    q0, q1, q2, q3 = q / jnp.sqrt(jnp.sum(q**2))
    theta = jnp.arcsin(jnp.clip(2 * (q0 * q2 - q3 * q1), -1.0, 1.0))
    a = 2 * (q0 * q1 + q2 * q3)
    b = 1 - 2 * (q1**2 + q2**2)
    r2 = a**2 + b**2
    ok = r2 > 0  # phi is undefined at theta = +-90 deg; atan2(0, 0) = 0 there
    inv_r = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)
    cos_phi = jnp.where(ok, b * inv_r, 1.0)
    sin_phi = a * inv_r
    theta_dot = y[4] * cos_phi - y[5] * sin_phi
    tilt = jnp.arccos(jnp.clip(q0**2 - q1**2 - q2**2 + q3**2, -1.0, 1.0))
    return theta, theta_dot, tilt


def pitch_signal(y: Array) -> tuple[Array, Array, Array]:
    """``(sin(theta), theta_dot, cos(tilt))`` of states with the components on the leading
    axis (13, ...): the values of :func:`pitch_terms` before their inverse sine and cosine,
    with one division and one square root (``cos(phi)``, ``sin(phi)`` of the pitch rate
    from the unnormalised quaternion, whose norm cancels). The sweep engine tracks these
    on every step and takes the angles only where it needs them (turning points, the end
    of the record): ``arcsin`` and ``arccos`` are monotone, so the largest tilt is
    ``arccos`` of the smallest cosine."""
    q0, q1, q2, q3 = y[6], y[7], y[8], y[9]
    inv_norm2 = 1.0 / (q0**2 + q1**2 + q2**2 + q3**2)
    sin_theta = jnp.clip(2 * (q0 * q2 - q3 * q1) * inv_norm2, -1.0, 1.0)
    a = 2 * (q0 * q1 + q2 * q3)          # |q|^2 sin(phi) cos(theta)
    b = q0**2 - q1**2 - q2**2 + q3**2    # |q|^2 cos(phi) cos(theta) = |q|^2 cos(tilt)
    r2 = a**2 + b**2
    ok = r2 > 0  # phi is undefined at theta = +-90 deg; taken as 0 there (pitch_terms)
    inv_r = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)
    theta_dot = y[4] * jnp.where(ok, b * inv_r, 1.0) - y[5] * (a * inv_r)
    return sin_theta, theta_dot, b * inv_norm2


def angle_of_attack(system, y_end: Array) -> Array:
    """Total angle of attack at the centre of pressure (rad) of a state."""
    r_cp = jnp.stack([0.0 * system.z_cp, 0.0 * system.z_cp, system.z_cp])
    v_c = y_end[0:3] + jnp.cross(y_end[3:6], r_cp)
    return jnp.arctan2(jnp.sqrt(v_c[0] ** 2 + v_c[1] ** 2 + 1e-300), v_c[2])


def tracker_finalize(s: TrackerState, final_alpha: Array, solver_ok: Array) -> dict:
    """Metrics and class from a tracker that has seen the whole record.

    Returns a dict of arrays: ``class`` (int index into :data:`CLASSES`), ``damping_ratio``,
    ``period_s`` (NaN without a resolved cycle), ``amplitude_deg`` (final half-amplitude for a
    limit cycle, 0 for motion that settles, NaN for divergence), ``cycles``,
    ``descent_speed`` (mean over the second half of the record, m/s), ``final_alpha_deg``,
    ``max_tilt_deg``.
    """
    s = _observe(s, s.t_last, s.v_last, jnp.asarray(True))  # the end of the record
    n = s.n_cycles
    has = n > 0
    damping = jnp.where(has, s.xi_sum / jnp.maximum(n, 1), jnp.nan)
    period = jnp.where(has, s.period_sum / jnp.maximum(n, 1), jnp.nan)
    quiet = (s.n_ext == 0) | (s.t_last - s.ext_t[3] > SETTLE_WINDOW_S)
    settled = quiet | (s.last_amplitude < RESOLVED_AMPLITUDE_DEG * _DEG)
    xi_end = jnp.where(n >= 2, 0.5 * (s.last_xi[0] + s.last_xi[1]), s.last_xi[1])
    growing = has & (xi_end < -STEADY_XI) & ~settled
    steady = has & (jnp.abs(xi_end) < STEADY_XI) & ~settled
    tumbled = ~(s.max_tilt < DIVERGENCE_TILT_DEG * _DEG)
    divergent = tumbled | ~solver_ok | growing | ~jnp.isfinite(final_alpha)
    alpha_deg = final_alpha / _DEG
    cls = jnp.where(
        divergent, DIVERGENT,
        jnp.where(steady, LIMIT_CYCLE,
                  jnp.where(has, CONVERGENT,
                            jnp.where(alpha_deg < GLIDE_ALPHA_DEG, CRITICALLY_DAMPED,
                                      STEADY_GLIDE))))
    amplitude = jnp.where(cls == LIMIT_CYCLE, s.last_amplitude / _DEG,
                          jnp.where(cls == DIVERGENT, jnp.nan, 0.0))
    descent = (s.z_last - s.z_mid) / (s.t_last - s.t_mid)
    return {"class": cls, "damping_ratio": damping, "period_s": period,
            "amplitude_deg": amplitude, "cycles": n, "descent_speed": descent,
            "final_alpha_deg": alpha_deg, "max_tilt_deg": s.max_tilt / _DEG}


def metrics_from_signal(ts: Array, theta: Array, *, theta_dot: Array | None = None,
                        tilt: Array | None = None, z_D: Array | None = None, final_alpha=0.0,
                        solver_ok=True) -> dict:
    """Section 9 metrics of a pitch signal ``theta`` (rad) sampled at ``ts`` (s).

    ``theta_dot`` (rad/s) defaults to central differences, ``tilt`` (rad) to ``|theta|``,
    ``z_D`` (m) to zeros; ``final_alpha`` (rad) is the angle of attack at the end of the
    record. Jittable, vmappable, differentiable."""
    if theta_dot is None:
        theta_dot = jnp.gradient(theta, ts)
    tilt = jnp.abs(theta) if tilt is None else tilt
    z_D = jnp.zeros_like(theta) if z_D is None else z_D
    t1 = ts[-1]

    def step(state, x):
        return tracker_segment(state, *x, t1), None

    xs = (ts[:-1], theta[:-1], theta_dot[:-1], ts[1:], theta[1:], theta_dot[1:], tilt[1:],
          z_D[1:])
    init = tracker_init(ts[0], theta[0], z_D[0])._replace(max_tilt=tilt[0])
    state, _ = jax.lax.scan(step, init, xs)
    return tracker_finalize(state, jnp.asarray(final_alpha, theta.dtype),
                            jnp.asarray(solver_ok))


def metrics_from_samples(system, ts: Array, ys: Array, solver_ok=True) -> dict:
    """Section 9 metrics of a trajectory sampled at ``ts`` (T,) with states ``ys`` (T, 13).
    Jittable and vmappable; differentiable with respect to ``ys``."""
    from .kinematics import pitch, tilt

    ok = jnp.asarray(solver_ok) & jnp.all(jnp.isfinite(ys))
    return metrics_from_signal(ts, pitch(ys[:, 6:10]), theta_dot=pitch_rate(ys),
                               tilt=tilt(ys[:, 6:10]), z_D=ys[:, 12],
                               final_alpha=angle_of_attack(system, ys[-1]), solver_ok=ok)


def assess_arrays(system, theta0_deg=30.0, t1=60.0, *, dt=0.01, config=None) -> dict:
    """:func:`assess` as a dict of JAX arrays (jittable; differentiable in ``system``), the
    solve configured by ``config`` (a :class:`paradyn_jax.SolverConfig`; default
    :data:`paradyn_jax.solver_config.TRAJECTORY`)."""
    from .release import initial_state
    from .simulate import simulate
    from .solver_config import TRAJECTORY

    n = int(round(float(t1) / dt)) + 1
    ts = jnp.linspace(0.0, t1, n)
    sol = simulate(system, initial_state(system, theta0_deg), ts,
                   config=TRAJECTORY if config is None else config, throw=False)
    ys = jnp.where(jnp.isfinite(sol.ys), sol.ys, jnp.nan)
    out = metrics_from_samples(system, ts, ys, sol.ok)
    out["steps"] = sol.num_steps
    return out


def to_python(metrics: dict) -> dict:
    """Arrays of one case to plain Python values: the class by its name, counts as ints,
    undefined (non-finite) numbers as None (:func:`paradyn_jax.io.json_safe`)."""
    from .io import json_safe

    out = {}
    for key, value in metrics.items():
        v = np.asarray(value)
        if key == "class":
            out[key] = CLASSES[int(v)]
        elif key in ("cycles", "steps"):
            out[key] = int(v)
        else:
            out[key] = json_safe(float(v))
    return out


def assess(system, theta0_deg: float = 30.0, t1: float = 60.0, *, dt: float = 0.01,
           config=None, rtol: float | None = None, atol: float | None = None,
           **deprecated) -> dict:
    """The large-disturbance assessment of docs/model.md section 9.

    Starts pitched by ``theta0_deg`` about ``y_B`` with vertical air-relative velocity ``V_e``
    and integrates to ``t1`` s, sampling theta every ``dt`` s (<= 0.01 s).

    Args:
        config: the :class:`paradyn_jax.SolverConfig` (default
            :data:`paradyn_jax.solver_config.TRAJECTORY`); ``rtol``, ``atol``: shorthand for
            ``config.replace(rtol=..., atol=...)``; ``solver=`` and the other loose keywords
            of the first release still work, with a ``DeprecationWarning``.

    Returns:
        ``{"class", "damping_ratio", "period_s", "amplitude_deg", "cycles", "descent_speed",
        "final_alpha_deg", "max_tilt_deg", "steps"}`` as Python values (the ``paradyn assess
        --json`` object; undefined values are None).
    """
    from . import solver_config as configs
    from .errors import ParadynError, finite_number, known_now, positive_number
    from .simulate import _known_deprecated

    if not dt <= 0.01 + 1e-15:
        raise ParadynError(f"dt: must be <= 0.01 s, got {dt}")
    t1 = positive_number("assess: t1", t1)
    if not known_now((system, theta0_deg)):
        raise ParadynError(
            "assess: returns Python numbers, so it cannot run under jax.jit, jax.grad or "
            "jax.vmap; use paradyn_jax.assessment.assess_arrays (the same metrics as "
            "arrays) there, pj.large_disturbance_sensitivities for derivatives, or pj.sweep "
            "for many cases")
    finite_number("assess: theta0_deg", theta0_deg)
    config = configs.resolve(config, configs.TRAJECTORY, "assess", rtol=rtol, atol=atol,
                             **_known_deprecated(deprecated, "assess"))
    from .cache import cacheable_errors
    with cacheable_errors():   # the status is the check; the program can then be cached
        out = _assess_jit(system, jnp.asarray(theta0_deg, dtype=system.D0.dtype), float(t1),
                          float(dt), config)
    return to_python(out)


@filter_jit
def _assess_jit(system, theta0_deg, t1, dt, config):
    # t1 and dt (Python floats) and the configuration's static parts select the program;
    # the system and the release angle are traced. Traced inside
    # paradyn_jax.cache.cacheable_errors (no host callback), so that the persistent
    # compilation cache can keep it: the solve's result is the check (the status).
    return assess_arrays(system, theta0_deg, t1, dt=dt, config=config)
