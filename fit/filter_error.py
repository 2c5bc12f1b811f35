"""The filter-error method: identification in turbulence (Jategaonkar, *Flight Vehicle System
Identification*, 2nd ed., chapter 5).

Turbulence that no canopy model predicts makes the output-error fit (:func:`fit.identify`:
simulate from the initial state, compare) fail: the simulated motion drifts away from the
measured one, and the misfit is no longer measurement noise. The filter-error method runs
the extended Kalman filter of :mod:`fit.kalman` over the model, with a random force and
moment as process noise, and minimises the negative log-likelihood of its innovations

    NLL(theta) = 1/2 sum_k ( nu_k^T S_k^-1 nu_k + log det S_k + m_k log 2 pi )

over

- the free physical parameters ``theta`` shared by the drops (internal coordinates of
  :class:`fit.parameters.ParameterSpec`, as the output-error fit),
- per drop, the logarithms of the process-noise spectral densities, estimated, not fixed,
  within :data:`NOISE_BOUNDS` of their first guess: those of a random force and moment on
  the body (:data:`DEFAULT_NOISE_GROUPS`: lateral and axial force, lateral and axial moment),
  which drive the velocity and the rates through ``(M_B + A)^-1``. By default
  (:class:`FilterErrorOptions` ``noise_model="markov2"``) the force is coloured, the
  critically damped second-order Gauss-Markov process (twelve more states), smooth as gusts
  are, and its correlation time is estimated too: gusts are correlated over seconds, the
  pendulum's own time scale, and a white-noise model of them biases the added mass (on the
  test drop by 3-5 sigma). ``"markov"`` makes it a first-order process (six more states),
  ``"force"`` takes the force white, ``"state"`` puts independent densities on error-state
  components;
- per drop, optionally the steady wind (``FitOptions(wind=True)``), the biases of ``gyro``
  and ``accel`` when they are fitted, and the log-scales of the signals' sigmas
  (``FilterErrorOptions(estimate_sigma=True)``).

The initial state is the filter's prior: the file's ``/initial_state`` or the estimate of
:func:`fit.prepare.estimate_start`, with a diagonal ``P0`` (:class:`FilterErrorOptions`
``initial_std`` / ``known_initial_std``); the filter corrects it from the first samples, so
it is not a parameter.

The optimiser is Fisher scoring (Gauss-Newton on the likelihood) with Levenberg-Marquardt
damping (:func:`fisher_scoring`): at each point one forward-mode pass (``jax.jacfwd`` of the
innovations and their covariances through the filter) gives the exact gradient and the
Fisher information ``F = sum_k [ J_k^T S_k^-1 J_k + 1/2 tr(S_k^-1 dS_k S_k^-1 dS_k) ]``
(:func:`fit.kalman.innovation_information`); trial steps evaluate the likelihood only. The
covariance of the estimate is ``F^-1`` at the optimum (not scaled by a residual variance:
the noise is part of the model), its physical block the marginal over the nuisance
(entries at a bound held fixed). No finite differences anywhere. No scan or horizon
continuation either: the filter keeps the state on the data, so the likelihood does not have
the output-error cost's many minima of a drifting phase.

The result is a :class:`FilterErrorResult`, a :class:`fit.FitResult` that also carries the
process-noise estimates and the whiteness of the normalised innovations: for a model that
explains the data they are white with unit variance (``chi2_per_n`` ~ 1). Each drop's
``whiteness`` follows the project's rule (:func:`fit.statistics.whiteness`); the result's
``whiteness`` adds the Ljung-Box statistic and the innovations' normalised mean and std
(:func:`fit.kalman.whiteness`).

Signals: every known one. ``gyro`` and ``accel`` with a constant bias each (3, fitted per
drop); ``accel`` (the specific force at the sensor, :func:`fit.signals.specific_force`) with
the ``"markov"`` noise model only: the accelerometer feels the random force itself, which the
Markov model carries as states (a white force would enter the measurement too).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from paradyn_jax.compiled import filter_jit, jit

from .errors import FitError
from .kalman import (ERROR_SIZE, ERROR_STATE_NAMES, NOISE_DISCRETIZATIONS,
                     TRANSITION_JACOBIANS, andrews_lags, channel_label, channels,
                     innovation_correlation_covariance, innovation_information,
                     innovation_scores, parachute_filter, score_covariance, signal_matrix,
                     whiteness)
from .result import DropFit, FitResult
from .signals import KNOWN_SIGNALS

#: Groups of the generalised random force (body axes, about O: ``F_x F_y F_z M_x M_y M_z``,
#: indices 0-5) that share one spectral density each: the lateral and the axial force, the
#: lateral and the axial moment (``noise_model="force"``, the default).
DEFAULT_NOISE_GROUPS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("force_lateral", (0, 1)), ("force_axial", (2,)), ("moment_lateral", (3, 4)),
    ("moment_axial", (5,)))

#: Groups of error-state components (:data:`fit.kalman.ERROR_STATE_NAMES` indices) for
#: ``noise_model="state"``: a random acceleration on the lateral (u, v) and axial (w)
#: velocity, a random angular acceleration on the lateral (p, q) and axial (r) rates.
STATE_NOISE_GROUPS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("vel_lateral", (0, 1)), ("vel_axial", (2,)), ("rate_lateral", (3, 4)),
    ("rate_axial", (5,)))

NOISE_MODELS = ("force", "markov", "markov2", "state")

#: The noise models whose random force is carried as states (a Gauss-Markov process of
#: estimated correlation time), with the order of its shaping filter.
MARKOV_ORDERS = {"markov": 1, "markov2": 2}

#: The covariances of the estimate the result can report (``FilterErrorOptions.covariance``).
COVARIANCES = ("larger", "robust", "fisher")

#: First guess of the random force's correlation time (``noise_model="markov"``), s, and its
#: upper bound; the lower bound is two integration steps.
FORCE_TIME_GUESS, FORCE_TIME_MAX = 1.0, 100.0

#: Names of the generalised random force's components (``noise_model="force"``).
FORCE_NAMES = ("F_x", "F_y", "F_z", "M_x", "M_y", "M_z")

#: First guesses of the densities by the kind of the group's first component.
DEFAULT_NOISE_GUESS = {"force": 1e3, "moment": 1e4,                      # N^2/s, N^2 m^2/s
                       "velocity": 0.05, "rate": 0.005,                  # m^2/s^3, rad^2/s^3
                       "attitude": 1e-5, "position": 1e-3}               # rad^2/s, m^2/s

#: First guesses of particular groups (the defaults' axial moment and axial rate): an
#: axisymmetric canopy feels little gust torque about its axis, and a density started small
#: grows in a few steps where the data need it, while one started too large shrinks only a
#: factor of a few per step (the likelihood is flat there).
DEFAULT_GROUP_GUESS = {"moment_axial": 1.0, "rate_axial": 1e-6}

#: The densities stay within these factors of their first guess: a density at the lower
#: bound means that component needs no noise; it is then held fixed in the covariance.
NOISE_BOUNDS = (1e-10, 1e6)

#: Bounds of the log-scales of the sigmas (``estimate_sigma``).
SIGMA_SCALE_BOUNDS = (math.log(1e-2), math.log(1e2))

#: Signals that carry a constant bias, fitted per drop (3 each, in the signal's units).
BIASED_SIGNALS = ("gyro", "accel")

#: Signals only the ``"markov"`` noise model fits: the accelerometer measures the random
#: force itself, which a white force (``"force"``, ``"state"``) puts in no state.
MARKOV_ONLY_SIGNALS = frozenset({"accel"})


#: The filter's default step over samples where only the inertial unit records (s,
#: :func:`average_imu`): the inertial unit averaged onto a 0.05 s grid (5 samples at 100 Hz;
#: every sample at 20 Hz), 1 % of the pendulum period and five times cheaper than a step at
#: every sample at 100 Hz. On 0.1 s, half the steps again, mu11 came out 0.02 higher than at
#: every sample on turbulent 40 s / 100 Hz drops (seed 16: 0.334 against 0.312 at every
#: sample and 0.312 at 0.05 s), whether the window means were corrected exactly, the
#: transition was the exact one or the process noise was discretised by either rule; at
#: 0.05 s most of it is gone on the 20 benchmark drops (mu11 above the truth on 15, median
#: +0.003; on 0.1 s on 20, mean +0.010; benchmarks/README.md).
#: ``None`` steps at every sample.
DEFAULT_FILTER_STEP = 0.05


#: The sandwich covariance's Bartlett window, s (``FilterErrorOptions.score_lag``): two
#: correlation times of the benchmark's gusts. The scores stay correlated over the gusts'
#: time scale where the filter's force misses their spectrum, and a shorter window truncates
#: that: on 20 turbulent 40 s / 100 Hz drops (second-order force, 0.1 s grid) the sigma
#: covered the truth within 3 sigma on 16 with 1 s and missed the three-drop fit (+3.2), on
#: 18 and the three-drop fit (+2.7) with 4 s; Andrews' automatic window (``"auto"``, from an
#: AR(1) of the scores) chose shorter ones and covered 15 (benchmarks/README.md). Those
#: counts predate the optimiser's mend (eight of those fits had stopped early, with sigmas
#: ten times too large); the windows have not been compared on converged fits since.
DEFAULT_SCORE_LAG = 4.0
#: The window of the innovation sandwich (:class:`FilterErrorOptions` ``innovation_lag``), s:
#: chosen on 20 turbulent benchmark drops (seeds 1-20 of ``bench_coverage.py``: 3 sigma
#: coverage 17/20 without it, 19/20 with it), then 19/20 on 20 others (seeds 21-40: 18/20
#: without).
DEFAULT_INNOVATION_LAG = 8.0


#: How many grid windows away :func:`average_imu` takes the means whose differences estimate
#: the signal's slope and curvature: over +-3 windows (+-0.15 s at 100 Hz and 0.05 s) they are
#: within 1 % of those of a 5 s oscillation, and each neighbour's noise enters a corrected
#: mean with a weight of 0.01 or less (0.04 with the next windows, ``L = 1``: consecutive
#: means of white noise then correlated by -0.07 and their variance rose 17 %).
CORRECTION_REACH = 3


def average_imu(time: np.ndarray, values: Mapping[str, np.ndarray], step: float | None
                ) -> tuple[np.ndarray, dict, dict]:
    """The inertial unit's samples averaged onto the filter's grid (``FilterErrorOptions
    filter_step``).

    The grid is every ``n``-th sample, ``n = round(step / dt)`` (``dt`` the median sample
    interval: 10 at 100 Hz and 0.1 s, 2 at 20 Hz), plus every sample where another signal
    (the GPS) has a value. At a grid sample ``k`` each channel of ``gyro`` and ``accel`` is
    the mean of the ``n`` samples at the offsets ``-(n // 2) .. (n - 1) // 2``: the windows
    tile the record, so every sample counts once (but for the outer samples of the first
    and last windows, whose mirrors lie outside the record). Samples are kept in pairs
    mirrored about the window's own centre, only where both are measured, so that a gap
    does not move the centre; the mean's variance is the raw one over the count (white
    sensor noise). The mean differs from the value at ``t_k`` by ``s' dt mean(o) + s''
    dt^2 mean(o^2) / 2`` (``mean(o) = -1/2`` for an even ``n``, 0 for an odd one; the
    second term 0.07 % of a period-5-s oscillation's amplitude at 100 Hz and 0.1 s). Both
    terms are taken off: the value at ``t_k`` is that of the quadratic whose averages over
    the kept samples of three windows :data:`CORRECTION_REACH` (``L``) apart are their
    means, so that the correction's noise is small and does not correlate consecutive
    means. The three are centred on ``k`` where both neighbours are measured, else
    one-sided over the next (previous) ``2 L`` windows: the record's ends, where the
    release's transient is fastest, and gaps. The filter then steps ``n`` times less
    often: its work scales with the steps, and at 10 Hz a step is still 2 % of the pendulum
    period.

    Args:
        time: (N,) sample times, s.
        values: name -> (N,) or (N, 3) signal, NaN where not sampled.
        step: the filter step wanted, s; ``None`` or one sample or less: every sample.

    Returns:
        ``(index (K,), values on the grid (name -> (K,...)), variance factors (name ->
        (K,...), 1 but for the averaged signals))``.
    """
    time = np.asarray(time, dtype=np.float64)
    N = time.size
    imu = [k for k in values if k in BIASED_SIGNALS]
    dt = float(np.median(np.diff(time))) if N > 1 else 0.0
    n = 1 if (step is None or dt <= 0) else max(1, round(step / dt))
    if n == 1 or not imu:
        return (np.arange(N), {k: np.asarray(v, np.float64) for k, v in values.items()},
                {k: np.ones_like(np.asarray(v, np.float64)) for k, v in values.items()})
    centres = np.arange(0, N, n)
    others = np.zeros(N, bool)
    for k, v in values.items():
        if k not in imu:
            v = np.asarray(v, np.float64)
            others |= np.isfinite(v).reshape(N, -1).any(axis=1)
    index = np.union1d(centres, np.flatnonzero(others))
    on_centre = np.isin(index, centres)
    # The window's offsets a..b (n of them; half a sample early for an even n), in pairs
    # mirrored about its own centre (a middle sample alone for an odd n).
    a, b = -(n // 2), (n - 1) // 2
    pairs = [(a + j, b - j) for j in range((n + 1) // 2)]
    out_v, out_s = {}, {}
    for k, v in values.items():
        v = np.asarray(v, np.float64)
        if k not in imu:
            out_v[k], out_s[k] = v[index], np.ones_like(v[index])
            continue
        flat = v.reshape(N, -1)
        C, m = centres.size, flat.shape[1]
        total, count = np.zeros((C, m)), np.zeros((C, m))
        first, second = np.zeros((C, m)), np.zeros((C, m))    # sums of o and o^2 kept
        for lo, hi in pairs:
            i_lo, i_hi = centres + lo, centres + hi
            inside = (i_lo >= 0) & (i_hi < N)
            x_lo = flat[np.clip(i_lo, 0, N - 1)]
            x_hi = flat[np.clip(i_hi, 0, N - 1)]
            kept = inside[:, None] & np.isfinite(x_lo) & np.isfinite(x_hi)
            both = 1.0 if lo != hi else 0.0                    # the middle sample once
            total += np.where(kept, x_hi + both * x_lo, 0.0)
            count += kept * (1.0 + both)
            first += kept * (hi + both * lo)
            second += kept * (hi * hi + both * lo * lo)
        good = count > 0
        safe = np.where(good, count, 1.0)
        mean = np.where(good, total / safe, np.nan)
        # The value at the grid time from the quadratic through three means
        # CORRECTION_REACH (L) windows apart, each mean that quadratic's average over its own
        # kept samples (its offsets' moments o1, o2): centred where both neighbours are
        # measured, else one-sided over the next (previous) 2 L windows (the record's ends,
        # gaps; the release's transient is fastest at the start, where an uncorrected slope
        # term alone was five times the mean's noise in the pitch rate). Their noise enters
        # a corrected mean with weights of order 1 / (L n) and 1 / L^2 (lag L, not lag 1).
        L = CORRECTION_REACH
        o1, o2 = first / safe, second / safe
        t_c = time[centres][:, None]
        value = np.full_like(mean, np.nan)
        c = np.arange(C)
        for stencil in ((-L, 0, L), (0, L, 2 * L), (0, -L, -2 * L)):
            ok = (c + min(stencil) >= 0) & (c + max(stencil) < C)
            cc = c[ok]
            rows, rhs = [], []
            for s_j in stencil:
                lag = t_c[cc + s_j] - t_c[cc]                           # (K, 1) s
                shift = lag + dt * o1[cc + s_j]                         # (K, m)
                rows.append(np.stack([np.ones_like(shift), shift, 0.5 * (
                    lag**2 + 2.0 * lag * dt * o1[cc + s_j] + dt**2 * o2[cc + s_j])], -1))
                rhs.append(mean[cc + s_j])
            A = np.stack(rows, axis=-2)                                  # (K, m, 3, 3)
            b = np.stack(rhs, axis=-1)                                   # (K, m, 3)
            fine = np.isfinite(b).all(-1) & ~np.isfinite(value[cc])
            A = np.where(fine[..., None, None], A, np.eye(3))
            b = np.where(fine[..., None], b, 0.0)
            a = np.linalg.solve(A, b[..., None])[..., 0, 0]
            value[cc] = np.where(fine, a, value[cc])
        # A window with no stencil (a short record, gaps all round) keeps its plain mean.
        mean = np.where(np.isfinite(value), value, mean)
        grid = np.full((index.size, flat.shape[1]), np.nan)
        scale = np.ones_like(grid)
        grid[on_centre] = mean
        scale[on_centre] = 1.0 / safe
        shape = (index.size,) + v.shape[1:]
        out_v[k], out_s[k] = grid.reshape(shape), scale.reshape(shape)
    return index, out_v, out_s


def _kind(noise_model: str, index: int) -> str:
    if noise_model != "state":
        return ("force", "moment")[index // 3]
    return ("velocity", "rate", "attitude", "position")[index // 3]


def noise_units(noise_model: str, index: int) -> str:
    """Units of the process-noise density on component ``index`` (of the generalised force
    for ``noise_model="force"``, of the error state for ``"state"``)."""
    return {"force": "N^2/s", "moment": "N^2 m^2/s", "velocity": "m^2/s^3",
            "rate": "rad^2/s^3", "attitude": "rad^2/s",
            "position": "m^2/s"}[_kind(noise_model, index)]


@dataclass(frozen=True)
class FilterErrorOptions:
    """Settings of the filter-error method (:func:`identify_filter_error`), beside the
    :class:`fit.FitOptions` that carries them (``FitOptions(process_noise=True,
    filter_error=FilterErrorOptions(...))``).

    Attributes:
        substeps: fixed RK4 steps per sample interval (default 1: at 10-100 Hz a step is a
            small fraction of the ~5 s pendulum period).
        transition_jacobian: ``"flow"`` (default) or ``"taylor"``: how the filter gets the
            covariance's transition matrix (:func:`fit.kalman.ekf`): the exact Jacobian of
            the RK4 step, or the RK4 transition of the model linearised halfway along the
            step (:func:`fit.kalman.midpoint_transition`, ``O(dt^3)`` apart). Warm, the two
            cost the same per pass within 15 % on a turbulent drop; the flow's Fisher
            information compiles in a third of the time.
        filter_step: the filter's step where only ``gyro`` and ``accel`` record, s: the
            inertial unit's samples are averaged onto it, their variance divided by the
            count (:func:`average_imu`; default 0.05, :data:`DEFAULT_FILTER_STEP`); ``None``:
            a step at every sample.
        noise_discretization: ``"euler"`` or ``"trapezoid"`` (:mod:`fit.kalman`; default
            ``"trapezoid"``).
        noise_model: where the process noise enters. ``"force"``: a white random
            generalised force ``tau_w`` on the body (body axes, about O) with diagonal
            spectral density ``Q_tau``, so that ``Q_c = (M_B + A)^-1 Q_tau (M_B + A)^-T``
            on the velocity and rate errors: a force at O also turns the body (the rigid
            body's coupling ``K1`` and the added mass ``A15``), and the noise of the
            velocity and the rates is correlated accordingly. ``"state"``: independent
            densities on error-state components. ``"markov"``: the random force is coloured,
            a first-order Gauss-Markov process of correlation time ``T`` (estimated, one per
            drop) carried as six more states (:func:`fit.kalman.forced_vector_field`), its
            driving noise of the densities of the groups (turbulence correlated over the
            pendulum's time scale, as :func:`fit.synth.synthesize` makes it).
            ``"markov2"`` (default): the critically damped second-order Gauss-Markov
            force, two such lags in cascade through an auxiliary force (twelve more states),
            correlation ``(1 + |s| / T) exp(-|s| / T)``: smooth at ``s = 0`` as gusts are
            (the first order's ``exp(-|s| / T)`` has a cusp there), with the curvature
            ``-1 / T^2`` of a Gaussian correlation ``exp(-s^2 / (2 T^2))``.
        noise_groups: ``((name, indices), ...)`` sharing one density each: indices of
            ``F_x F_y F_z M_x M_y M_z`` (0-5) for ``"force"``, of the error state
            (:data:`fit.kalman.ERROR_STATE_NAMES`, 0-11) for ``"state"`` (default
            :data:`DEFAULT_NOISE_GROUPS` or :data:`STATE_NOISE_GROUPS`).
        noise_guess: name -> first-guess density (default :data:`DEFAULT_GROUP_GUESS`, else
            by kind, :data:`DEFAULT_NOISE_GUESS`); the estimate stays within
            :data:`NOISE_BOUNDS` times it.
        initial_std: the prior's standard deviations of an estimated start: velocity (m/s),
            rates (rad/s), attitude (rad), position (m) (default 1, 0.1, 0.1, 2).
        known_initial_std: the same for a start the file gives (default 0.01, 0.001, 0.001,
            0.1).
        estimate_sigma: also estimate one log-scale of each signal's sigma (default False:
            the files' sigmas).
        covariance: which covariance the result's ``std`` and ``covariance`` report:
            ``"fisher"``, ``F^-1``; ``"robust"``, the sandwich ``F^-1 G F^-1`` with ``G`` the
            covariance of the per-sample scores (:func:`fit.kalman.score_covariance`); or
            ``"larger"`` (default): per entry the larger of the two standard deviations, with
            the correlations of ``F^-1``. Both are in the result (``std_fisher``,
            ``std_robust``). ``F^-1`` is too small where the innovations are not white with
            the filter's ``S`` (the filter's Gauss-Markov force is never the gusts' own
            spectrum); the sandwich is then right on long records but is itself an estimate,
            noisy and biased low on short ones (the scores sum to zero at the optimum, which
            takes their lag products down with them): the larger of the two covers both.
            With ``innovation_lag`` set, ``"larger"`` takes the larger of three: also the
            sandwich whose middle comes from the innovations' autocorrelation over the
            record (:func:`fit.kalman.innovation_correlation_covariance`, ``std_innovation``
            in the result), which sees the slow correlation gusts leave in the innovations
            where the scores' own lag products are too noisy to.
        innovation_lag: that sandwich's window, s (Bartlett weights; default
            :data:`DEFAULT_INNOVATION_LAG`, 8 s; at most a quarter of the record), or None:
            not computed. It is computed once, at the estimate.
        score_lag: the correlation of the scores counted in ``G`` over this many seconds
            (Bartlett weights; default :data:`DEFAULT_SCORE_LAG`, 4 s; at most a tenth of
            the record), or ``"auto"``:
            the window chosen from the physical parameters' scores at the estimate
            (:func:`fit.kalman.andrews_lags`, Andrews' AR(1) plug-in bandwidth).
        fisher_every: the Fisher information is recomputed every this many accepted steps
            (and before convergence is declared); in between, reverse-mode gradients and a
            BFGS update of it (:func:`fisher_scoring`; default 4, 1: every step).
        iterations: most Fisher-scoring iterations (default 40).
        threads: the drops' filters run at once on this many threads (default ``None``: one
            per core the process may use, :func:`paradyn_jax.devices.available_cores`, at
            most one per drop; 1: one drop after another). The filter is a sequential loop
            that runs on one core, so on a three-drop fit two cores take about half the
            time of one; the estimate is the same either way.
        tol: converged when the undamped step would lower the NLL by less than this, or two
            accepted steps in a row lower it by less (default 0.05).
    """

    substeps: int = 1
    noise_discretization: str = "trapezoid"
    transition_jacobian: str = "flow"
    filter_step: float | None = DEFAULT_FILTER_STEP
    noise_model: str = "markov2"
    noise_groups: tuple | None = None
    noise_guess: Mapping[str, float] | None = None
    initial_std: tuple[float, float, float, float] = (1.0, 0.1, 0.1, 2.0)
    known_initial_std: tuple[float, float, float, float] = (0.01, 0.001, 0.001, 0.1)
    estimate_sigma: bool = False
    covariance: str = "larger"
    score_lag: float | str = DEFAULT_SCORE_LAG
    innovation_lag: float | None = DEFAULT_INNOVATION_LAG
    fisher_every: int = 4
    iterations: int = 40
    tol: float = 0.05
    threads: int | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        if self.transition_jacobian not in TRANSITION_JACOBIANS:
            raise FitError(f"transition_jacobian: must be one of "
                           f"{', '.join(TRANSITION_JACOBIANS)}, got "
                           f"{self.transition_jacobian!r}")
        if self.filter_step is not None:
            v = self.filter_step
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise FitError(f"filter_step: must be a number of seconds > 0 or None, got "
                               f"{v!r}")
            set_(self, "filter_step", float(v))
        if self.noise_discretization not in NOISE_DISCRETIZATIONS:
            raise FitError(f"noise_discretization: must be one of "
                           f"{', '.join(NOISE_DISCRETIZATIONS)}, got "
                           f"{self.noise_discretization!r}")
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(
                self.threads, (int, np.integer)) or self.threads < 1):
            raise FitError(f"threads: must be a whole number >= 1 or None, got "
                           f"{self.threads!r}")
        for name in ("substeps", "iterations", "fisher_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise FitError(f"{name}: must be a whole number >= 1, got {v!r}")
            set_(self, name, int(v))
        if not (isinstance(self.tol, (int, float)) and self.tol > 0):
            raise FitError(f"tol: must be a number > 0, got {self.tol!r}")
        if self.noise_model not in NOISE_MODELS:
            raise FitError(f"noise_model: must be one of {', '.join(NOISE_MODELS)}, got "
                           f"{self.noise_model!r}")
        size = 6 if self.noise_model != "state" else ERROR_SIZE
        what = ("generalised-force components 0-5 (F_x F_y F_z M_x M_y M_z)"
                if self.noise_model != "state" else
                f"error-state components 0-{ERROR_SIZE - 1} ({', '.join(ERROR_STATE_NAMES)})")
        default = DEFAULT_NOISE_GROUPS if self.noise_model != "state" else STATE_NOISE_GROUPS
        groups, seen = [], set()
        for item in (default if self.noise_groups is None else self.noise_groups):
            try:
                name, idx = item
                idx = tuple(int(i) for i in idx)
            except (TypeError, ValueError):
                raise FitError(f"noise_groups: each must be (name, indices), got "
                               f"{item!r}") from None
            if not idx or any(i < 0 or i >= size for i in idx) or seen & set(idx):
                raise FitError(f"noise_groups {name}: indices must be distinct {what}, got "
                               f"{idx}")
            seen |= set(idx)
            groups.append((str(name), idx))
        if not groups:
            raise FitError("noise_groups: at least one group is needed")
        set_(self, "noise_groups", tuple(groups))
        guess = dict(self.noise_guess or {})
        for k, v in guess.items():
            if k not in dict(groups):
                raise FitError(f"noise_guess {k!r}: not a noise group "
                               f"({', '.join(n for n, _ in groups)})")
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise FitError(f"noise_guess {k}: must be a number > 0, got {v!r}")
        set_(self, "noise_guess", None if self.noise_guess is None else dict(guess))
        for name in ("initial_std", "known_initial_std"):
            v = tuple(float(s) for s in getattr(self, name))
            if len(v) != 4 or not all(math.isfinite(s) and s > 0 for s in v):
                raise FitError(f"{name}: must be 4 numbers > 0 (velocity, rates, attitude, "
                               f"position), got {getattr(self, name)!r}")
            set_(self, name, v)
        set_(self, "estimate_sigma", bool(self.estimate_sigma))
        if self.covariance not in COVARIANCES:
            raise FitError(f"covariance: must be one of {', '.join(COVARIANCES)}, got "
                           f"{self.covariance!r}")
        if self.score_lag != "auto" and not (isinstance(self.score_lag, (int, float))
                                             and self.score_lag >= 0):
            raise FitError(f"score_lag: must be a number of seconds >= 0 or 'auto', got "
                           f"{self.score_lag!r}")
        if self.innovation_lag is not None and not (
                isinstance(self.innovation_lag, (int, float))
                and not isinstance(self.innovation_lag, bool)
                and math.isfinite(self.innovation_lag) and self.innovation_lag >= 0):
            raise FitError(f"innovation_lag: must be a number of seconds >= 0 or None, got "
                           f"{self.innovation_lag!r}")

    def guess_of(self, group: str) -> float:
        """The first-guess density of a noise group."""
        if self.noise_guess and group in self.noise_guess:
            return float(self.noise_guess[group])
        if group in DEFAULT_GROUP_GUESS:
            return DEFAULT_GROUP_GUESS[group]
        return DEFAULT_NOISE_GUESS[_kind(self.noise_model, dict(self.noise_groups)[group][0])]


# -- the layout of one drop's parameters --------------------------------------------------------

@dataclass(frozen=True)
class DropLayout:
    """The static (hashable) layout of one drop's local parameter vector ``z``:
    the ``P`` physical coordinates, then the log-densities of the noise groups, the log of
    the force's correlation time (``"markov"``), the wind (3, when fitted), the bias of each
    signal of :data:`BIASED_SIGNALS` fitted (3 each), the log-scales of the sigmas (one per
    signal, when estimated). Equal layouts and shapes share one compiled program."""

    specs: tuple
    names: tuple
    groups: tuple
    noise_model: str
    wind: bool
    biased: tuple
    estimate_sigma: bool
    substeps: int
    noise_discretization: str
    transition_jacobian: str = "flow"

    @property
    def n_phys(self) -> int:
        return len(self.specs)

    def blocks(self) -> dict[str, slice]:
        """name -> slice of ``z``: ``phys``, ``noise``, ``force_time``, ``wind``,
        ``<signal>_bias``, ``sigma_scale`` (empty slices for absent blocks)."""
        sizes = [("phys", self.n_phys), ("noise", len(self.groups)),
                 ("force_time", 1 if self.noise_model in MARKOV_ORDERS else 0),
                 ("wind", 3 if self.wind else 0)]
        sizes += [(f"{n}_bias", 3) for n in self.biased]
        sizes += [("sigma_scale", len(self.names) if self.estimate_sigma else 0)]
        out, start = {}, 0
        for name, n in sizes:
            out[name] = slice(start, start + n)
            start += n
        return out

    @property
    def size(self) -> int:
        return self.blocks()["sigma_scale"].stop

    def labels(self) -> list[str]:
        """A label per entry of ``z``."""
        b = self.blocks()
        out = [s.name for s in self.specs] + [f"noise_{g}" for g, _ in self.groups]
        out += ["force_time"][:b["force_time"].stop - b["force_time"].start]
        out += ["wind_n", "wind_e", "wind_d"][:b["wind"].stop - b["wind"].start]
        for n in self.biased:
            out += [f"{n}_bias_{c}" for c in "xyz"]
        out += [f"sigma_scale_{n}" for n in self.names][
            :b["sigma_scale"].stop - b["sigma_scale"].start]
        return out


def _model(layout: DropLayout, z, data, system):
    """The filter's inputs from the local parameters ``z``: the system, the prior
    ``(x0, P0)``, ``Q_c``, ``R`` (m,), the measurement offsets (m,) and the force's
    correlation time (``None`` but for ``"markov"``)."""
    import paradyn_jax as pj
    from paradyn_jax.eom import prepare_system
    from .parameters import apply_physical
    b = layout.blocks()
    system, _ = apply_physical(system, layout.specs, z[b["phys"]])
    if layout.wind:
        system = pj.replace(system, wind_ned=z[b["wind"]])
    prepared = prepare_system(system)
    size = 6 if layout.noise_model != "state" else ERROR_SIZE
    q = jnp.zeros(size, z.dtype)
    for g, (_, idx) in enumerate(layout.groups):
        q = q.at[jnp.asarray(idx)].set(jnp.exp(z[b["noise"]][g]))
    x0, P0, force_time = data["x0"], jnp.diag(data["P0"]), None
    if layout.wind:      # V_B = R^T (v_ground - wind): the start moves with the fitted wind
        x0 = x0.at[0:3].add(data["R0_T"] @ (data["wind0"] - z[b["wind"]]))
    if layout.noise_model == "force":
        Minv = jax.vmap(prepared.inverse.matvec)(jnp.eye(6, dtype=z.dtype))   # symmetric
        Q = jnp.zeros((ERROR_SIZE, ERROR_SIZE), z.dtype).at[:6, :6].set(
            Minv @ jnp.diag(q) @ Minv.T)
    elif layout.noise_model in MARKOV_ORDERS:
        force_time = jnp.exp(z[b["force_time"]][0])
        order = MARKOV_ORDERS[layout.noise_model]
        n = ERROR_SIZE + 6 * order
        driven = n - 6                    # the white noise drives the last six force states
        Q = jnp.zeros((n, n), z.dtype).at[driven:, driven:].set(jnp.diag(q))
        x0 = jnp.concatenate([x0, jnp.zeros(6 * order, z.dtype)])
        if order == 1:                    # the stationary covariance (fit.kalman)
            stationary = jnp.diag(0.5 * q * force_time)
        else:
            quarter = jnp.diag(0.25 * q * force_time)
            stationary = jnp.block([[quarter, quarter], [quarter, 2.0 * quarter]])
        P0 = jnp.zeros((n, n), z.dtype).at[:ERROR_SIZE, :ERROR_SIZE].set(P0).at[
            ERROR_SIZE:, ERROR_SIZE:].set(stationary)
    else:
        Q = jnp.diag(q)
    R = data["sigma2"]
    if layout.estimate_sigma:
        R = R * jnp.exp(2.0 * z[b["sigma_scale"]][data["channel_signal"]])
    offsets = jnp.zeros_like(R)
    for n in layout.biased:
        offsets = offsets.at[data[f"{n}_channels"]].set(z[b[f"{n}_bias"]])
    return system, x0, P0, Q, R, offsets, force_time


def _run(layout: DropLayout, z, data, system):
    system, x0, P0, Q, R, offsets, force_time = _model(layout, z, data, system)
    return parachute_filter(system, data["time"], data["y"] - offsets, data["mask"],
                            layout.names, x0, P0, Q, R, force_time=force_time,
                            sensor_position=data["sensor_position"], substeps=layout.substeps,
                            noise_discretization=layout.noise_discretization,
                            transition_jacobian=layout.transition_jacobian,
                            R_scale=data["r_scale"])


@filter_jit
def drop_nll(layout: DropLayout, z, data, system):
    """The NLL of one drop at its local parameters ``z`` (a large finite value where the
    filter fails)."""
    nll = _run(layout, z, data, system).nll
    return jnp.where(jnp.isfinite(nll), nll, jnp.inf)


@filter_jit
def drop_gradient(layout: DropLayout, z, data, system):
    """``(NLL, gradient)`` of one drop at ``z`` by reverse mode (``jax.value_and_grad``
    through the filter): a few likelihood evaluations' work, where the Fisher information
    (:func:`drop_jacobians`) costs one per parameter and more."""
    return jax.value_and_grad(lambda z: _run(layout, z, data, system).nll)(z)


@filter_jit
def drop_tangent(layout: DropLayout, z, direction, data, system):
    """The derivatives of one drop's innovations (N, m) and their covariances (N, m, m) at
    ``z`` along ``direction`` (one ``jax.jvp`` through the filter), and the filter's output."""
    def nu_S(z):
        out = _run(layout, z, data, system)
        return (out.innovations, out.S), out
    _, tangents, out = jax.jvp(nu_S, (z,), (direction,), has_aux=True)
    return tangents, out


@jit
def _information_of(J_nu, J_S, nu, S, mask):
    grad, fisher = innovation_information(J_nu, J_S, nu, S, mask)
    return grad, fisher, innovation_scores(J_nu, J_S, nu, S)


def drop_jacobians(layout: DropLayout, z, data, system):
    """``(out, J_nu (N, m, L), J_S (N, m, m, L))``: the filter's output at ``z`` and the
    derivatives of one drop's innovations and their covariances with respect to its ``L``
    local parameters.

    One :func:`drop_tangent` per parameter, one compiled program called ``L`` times, not one
    ``jax.jacfwd``: on the CPU the filter's small matrix algebra batched over all the
    tangents at once ran ten times slower per tangent than one tangent at a time (46 against
    5 ms a step for 17 parameters)."""
    z = jnp.asarray(z)
    eye = jnp.eye(z.shape[0], dtype=z.dtype)
    nus, Ss, out = [], [], None
    for j in range(z.shape[0]):
        (nu_j, S_j), o = jax.block_until_ready(drop_tangent(layout, z, eye[j], data, system))
        nus.append(nu_j)
        Ss.append(S_j)
        out = o
    return out, jnp.stack(nus, axis=-1), jnp.stack(Ss, axis=-1)


def _sensor_position(p) -> np.ndarray:
    """The accelerometer's position (3,) of a prepared drop (O when it has none)."""
    pos = getattr(p, "sensor_position", None)
    if pos is None and "accel" in p.drop.signals:
        pos = p.drop.signals["accel"].sensor_position
    return np.zeros(3) if pos is None else np.asarray(pos, dtype=np.float64)


# -- the problem ---------------------------------------------------------------------------------

@dataclass
class _Drop:
    prepared: Any
    layout: DropLayout
    data: dict
    columns: np.ndarray          # global index of each local entry
    lower: np.ndarray            # bounds of the local entries
    upper: np.ndarray
    labels: list
    time: np.ndarray = None      # the filter's grid (s) and the signals on it
    values: dict = None


class FilterErrorProblem:
    """The drops, their filters and the global parameter vector ``x``: the ``P`` physical
    coordinates shared by the drops, then each drop's local nuisance entries
    (:class:`DropLayout` order, without the physical block).

    Args:
        drops: :class:`fit.droptest.DropTest` objects or paths.
        free: the physical parameters (as :func:`fit.identify`).
        guess, signals, sigma, labels: as :func:`fit.identify`.
        wind: fit a steady wind per drop (needs ``vel_ned`` or ``pos_ned``).
        biases: the signals of :data:`BIASED_SIGNALS` whose bias is fitted where measured
            (default both).
        options: the :class:`FilterErrorOptions`.
    """

    def __init__(self, drops, free: Sequence[str], *, guess: Mapping[str, float] | None = None,
                 signals: Iterable[str] | None = None, sigma: Mapping[str, Any] | None = None,
                 labels: Sequence[str] | None = None, wind: bool = False,
                 biases: Iterable[str] = BIASED_SIGNALS,
                 options: FilterErrorOptions | None = None):
        from paradyn_jax.system import value as system_value
        from .parameters import ParameterSpec, physical_to_internal
        from .prepare import PreparedDrop, prepare_drop
        if not jax.config.jax_enable_x64:
            raise FitError("the fit computes in float64: call "
                           "jax.config.update('jax_enable_x64', True) first")
        self.options = options = options or FilterErrorOptions()
        drops = list(drops)
        if not drops:
            raise FitError("no drop to fit")
        free = list(free)
        if not free:
            raise FitError("free: at least one physical parameter is needed")
        if len(set(free)) != len(free):
            raise FitError(f"free: duplicate names in {', '.join(free)}")
        if signals is not None:
            signals = list(signals)
            bad = sorted(set(signals) & MARKOV_ONLY_SIGNALS)
            if bad and options.noise_model not in MARKOV_ORDERS:
                raise FitError(f"signals {', '.join(bad)}: the filter-error method fits them "
                               f"with noise_model 'markov' or 'markov2' only (not "
                               f"{options.noise_model!r})")
        prepared = []
        for k, d in enumerate(drops):
            if isinstance(d, PreparedDrop):
                p = d
            else:
                lab = labels[k] if labels is not None else None
                p = prepare_drop(d, label=lab, signals=signals, sigma=sigma)
                if p.file is None and lab is None:
                    p.label = f"drop{k + 1}"
            prepared.append(p)
        base = prepared[0].system
        self.specs = [ParameterSpec.of(n, base) for n in free]
        self.names = free
        self.guess = {n: float(system_value(base, n)) for n in free}
        for key, v in (guess or {}).items():
            if key not in free:
                raise FitError(f"guess {key!r}: not a free parameter ({', '.join(free)})")
            try:
                self.guess[key] = float(v)
            except (TypeError, ValueError):
                raise FitError(f"guess {key}: must be a number, got {v!r}") from None
        P = len(self.specs)
        self.n_phys = P
        xi0 = physical_to_internal(base, self.specs, self.guess)
        self.drops: list[_Drop] = []
        self._grids: list = []       # per drop: (grid times, name -> values on the grid)
        x0 = [xi0]
        lower = [np.full(P, -np.inf)]
        upper = [np.full(P, np.inf)]
        offset = P
        for p in prepared:
            names = p.names
            if options.noise_model not in MARKOV_ORDERS:
                names = tuple(n for n in names if n not in MARKOV_ONLY_SIGNALS)
                for n in sorted(set(p.names) - set(names)):
                    p.notes.append(f"{n} not fitted (the filter-error method fits it with "
                                   f"noise_model 'markov' or 'markov2' only)")
            if not names:
                raise FitError(f"{p.label}: no signal the filter-error method fits (it has "
                               f"{', '.join(p.names)})")
            wind_free = wind and ("vel_ned" in names or "pos_ned" in names)
            layout = DropLayout(specs=tuple(self.specs), names=names,
                                groups=options.noise_groups,
                                noise_model=options.noise_model, wind=wind_free,
                                biased=tuple(n for n in BIASED_SIGNALS
                                             if n in names and n in biases),
                                estimate_sigma=options.estimate_sigma,
                                substeps=options.substeps,
                                noise_discretization=options.noise_discretization,
                                transition_jacobian=options.transition_jacobian)
            data = self._data(p, names, layout)
            b = layout.blocks()
            z0 = np.zeros(layout.size)
            lo = np.full(layout.size, -np.inf)
            hi = np.full(layout.size, np.inf)
            z0[b["noise"]] = [math.log(options.guess_of(g)) for g, _ in layout.groups]
            lo[b["noise"]] = z0[b["noise"]] + math.log(NOISE_BOUNDS[0])
            hi[b["noise"]] = z0[b["noise"]] + math.log(NOISE_BOUNDS[1])
            if layout.noise_model in MARKOV_ORDERS:
                step = float(np.max(np.diff(np.asarray(data["time"])))) / options.substeps
                t_min = 2.0 * step
                z0[b["force_time"]] = math.log(max(FORCE_TIME_GUESS, 2 * t_min))
                lo[b["force_time"]] = math.log(t_min)
                hi[b["force_time"]] = math.log(FORCE_TIME_MAX)
            if layout.wind:
                z0[b["wind"]] = np.asarray(p.system.wind_ned, dtype=np.float64)
            lo[b["sigma_scale"]], hi[b["sigma_scale"]] = SIGMA_SCALE_BOUNDS
            n_local = layout.size - P
            cols = np.concatenate([np.arange(P), np.arange(offset, offset + n_local)])
            offset += n_local
            x0.append(z0[P:])
            lower.append(lo[P:])
            upper.append(hi[P:])
            self.drops.append(_Drop(prepared=p, layout=layout, data=data, columns=cols,
                                    lower=lo, upper=hi, labels=layout.labels(),
                                    time=self._grids[-1][0], values=self._grids[-1][1]))
        #: per drop, the global columns of its process-noise densities (its own alone)
        self.drop_noise_columns = [[int(d.columns[j]) for j in range(
            d.layout.blocks()["noise"].start, d.layout.blocks()["noise"].stop)]
            for d in self.drops]
        self.x0 = np.concatenate(x0)
        self.lower = np.concatenate(lower)
        self.upper = np.concatenate(upper)
        self.n_x = self.x0.size
        self.n_data = int(sum(np.asarray(d.data["mask"]).sum() for d in self.drops))
        self.evaluations = 0
        self._last_values: dict[int, tuple] = {}    # per drop, its last (z, NLL)
        self.score_lags = [0] * len(self.drops)     # the window of each drop's G, samples
        from paradyn_jax.devices import available_cores
        self.threads = min(options.threads or available_cores(), len(self.drops))
        self._compiled: set[str] = set()             # the kinds of pass run once already
        self._gradient_compile = None                # None, the compile thread, False once joined

    def compile_gradient_in_background(self) -> None:
        """Start compiling the reverse-mode gradient (:func:`drop_gradient`, the fit's
        costliest program to compile) on a thread of its own, by one call at :attr:`x0`.

        The fit needs it only after its first Fisher information and first step, and those
        run the filter on one core: on a machine with two or more cores the compile then
        costs no wall time of its own. :meth:`gradient` waits for it; a fit that ends
        before it needs the gradient leaves the compile to finish on its daemon thread.
        Nothing happens on one core, or when it has been started already."""
        from paradyn_jax.devices import available_cores
        if self._gradient_compile is not None or available_cores() < 2:
            return
        import threading
        d = self.drops[0]
        z = jnp.asarray(self.local(self.x0, 0))

        def compile_once():
            try:
                jax.block_until_ready(drop_gradient(d.layout, z, d.data, d.prepared.system))
            except Exception:   # the first call in the fit's own thread reports it
                pass
        # A daemon: a fit that fails before it needs the gradient exits without waiting.
        self._gradient_compile = threading.Thread(target=compile_once, daemon=True,
                                                  name="compile-gradient")
        self._gradient_compile.start()

    def _each_drop(self, kind: str, fn: Callable, ks: Sequence[int] | None = None) -> list:
        """``[fn(k, drop) for each drop]`` (or each ``k`` of ``ks``), the drops at once on
        :attr:`threads` threads (the CPU runs the programs of several threads side by side).
        The first pass of each ``kind`` runs the first drop alone, so that its programs are
        compiled once, not once per thread; ``fn`` returns host values (it waits for its own
        results)."""
        items = ([(k, self.drops[k]) for k in ks] if ks is not None
                 else list(enumerate(self.drops)))
        if self.threads <= 1:
            return [fn(k, d) for k, d in items]
        first = []
        if kind not in self._compiled:
            first = [fn(*items[0])]
            items = items[1:]
            self._compiled.add(kind)
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(min(self.threads, len(items))) as pool:
            return first + list(pool.map(lambda kd: fn(*kd), items))

    def _data(self, p, names, layout) -> dict:
        """The filter's data of one prepared drop (jax arrays)."""
        from paradyn_jax.kinematics import rotation_matrix
        from .parameters import initial_state_from_nuisance
        o = self.options
        index, grid, factors = average_imu(p.time, {n: p.values(n) for n in names},
                                           o.filter_step)
        y = signal_matrix(grid, names)
        r_scale = signal_matrix(factors, names)
        chans = channels(names)
        sig = np.array([p.sigma[n][0 if c is None else c] for n, c in chans])
        std = o.initial_std if p.initial_from == "estimated" else o.known_initial_std
        P0 = np.repeat(np.asarray(std, dtype=np.float64), 3) ** 2
        if "pos_ned" not in names:
            P0[9:12] = max(std[3], 1.0) ** 2
        x0 = np.asarray(initial_state_from_nuisance(jnp.asarray(p.eta0), jnp.asarray(p.q_ref)))
        # The start's air-relative velocity came from the ground velocity less the
        # configuration's wind; with the wind fitted it follows the fitted one (_model).
        R0 = np.asarray(rotation_matrix(jnp.asarray(x0[6:10])))
        self._grids.append((p.time[index], grid))
        return {"time": jnp.asarray(p.time[index]),
                "y": jnp.asarray(np.where(np.isfinite(y), y, 0.0)),
                "r_scale": jnp.asarray(np.where(np.isfinite(r_scale), r_scale, 1.0)),
                "mask": jnp.asarray(np.isfinite(y)), "sigma2": jnp.asarray(sig**2),
                "x0": jnp.asarray(x0), "P0": jnp.asarray(P0), "R0_T": jnp.asarray(R0.T),
                "wind0": jnp.asarray(np.asarray(p.system.wind_ned, dtype=np.float64)),
                "channel_signal": jnp.asarray([names.index(n) for n, _ in chans]),
                "sensor_position": jnp.asarray(_sensor_position(p)),
                **{f"{n}_channels": jnp.asarray([i for i, (c, _) in enumerate(chans)
                                                 if c == n], dtype=jnp.int32)
                   for n in layout.biased}}

    def local(self, x: np.ndarray, k: int) -> np.ndarray:
        """Drop ``k``'s local vector ``z`` at the global point ``x``."""
        return np.asarray(x)[self.drops[k].columns]

    def clip(self, x: np.ndarray) -> np.ndarray:
        return np.clip(x, self.lower, self.upper)

    def value(self, x: np.ndarray) -> float:
        """The total NLL at ``x``."""
        return sum(self.drop_values({k: x for k in range(len(self.drops))}).values())

    def drop_values(self, points: Mapping[int, np.ndarray]) -> dict[int, float]:
        """``{k: drop k's NLL at points[k]}`` (the drops at once): each drop's NLL depends
        on its own columns of ``x`` alone (the shared physical ones and its nuisances)."""
        self.evaluations += 1
        local = {k: self.local(x, k) for k, x in points.items()}
        known = {k: v for k, (z, v) in self._last_values.items()
                 if k in local and np.array_equal(z, local[k])}
        ks = sorted(set(local) - set(known))
        values = self._each_drop("value", lambda k, d: float(drop_nll(
            d.layout, jnp.asarray(local[k]), d.data, d.prepared.system)), ks) if ks else []
        fresh = dict(zip(ks, values))
        for k, v in fresh.items():
            self._last_values[k] = (local[k], v)
        return {k: known[k] if k in known else fresh[k] for k in sorted(local)}

    def gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``(NLL, gradient (n_x,))`` at ``x`` by reverse mode (:func:`drop_gradient`)."""
        self.evaluations += 1
        if self._gradient_compile:
            self._gradient_compile.join()
            self._gradient_compile = False
            self._compiled.add("gradient")           # drop 0's program exists: no solo pass
        g = np.zeros(self.n_x)
        total = 0.0

        def one(k, d):
            v, gk = drop_gradient(d.layout, jnp.asarray(self.local(x, k)), d.data,
                                  d.prepared.system)
            return float(v), np.asarray(gk)
        for d, (v, gk) in zip(self.drops, self._each_drop("gradient", one)):
            total += v
            g[d.columns] += gk
        if not (math.isfinite(total) and np.all(np.isfinite(g))):
            return math.inf, g
        return total, g

    def information(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, list,
                                                  np.ndarray]:
        """``(NLL, gradient (n_x,), Fisher information (n_x, n_x), per-drop filter outputs,
        score covariance G (n_x, n_x))`` at ``x`` (``G``: :func:`fit.kalman.score_covariance`
        of each drop's per-sample scores over ``FilterErrorOptions.score_lag``, summed over
        the independent drops)."""
        self.evaluations += 1
        g = np.zeros(self.n_x)
        F = np.zeros((self.n_x, self.n_x))
        G = np.zeros((self.n_x, self.n_x))
        outs, total = [], 0.0

        innovations = []    # each drop's innovation derivatives, for innovation_covariance

        def one(k, d):
            out, J_nu, J_S = drop_jacobians(d.layout, jnp.asarray(self.local(x, k)), d.data,
                                            d.prepared.system)
            # Blocking, one program at a time per thread. (The stops once seen here, every
            # thread asleep, were batched LAPACK solves waiting inside XLA's intra-op pool;
            # the information no longer calls them: fit.kalman.small_spd_inverse.)
            gk, Fk, sk = jax.block_until_ready(
                _information_of(J_nu, J_S, out.innovations, out.S, out.mask))
            sk = np.asarray(sk)
            lags = score_window(self.options.score_lag, sk, d.time, self.n_phys)
            return (jax.tree.map(np.asarray, out), np.asarray(gk), np.asarray(Fk), lags,
                    score_covariance(sk, lags), np.asarray(J_nu))
        for k, (d, (out, gk, Fk, lags, Gk, J_nu)) in enumerate(
                zip(self.drops, self._each_drop("information", one))):
            total += float(out.nll)
            c = d.columns
            g[c] += gk
            F[np.ix_(c, c)] += Fk
            self.score_lags[k] = lags
            G[np.ix_(c, c)] += Gk
            outs.append(out)
            innovations.append(J_nu)
        if not math.isfinite(total):
            total = math.inf
        self._last_pass = (np.array(x, dtype=np.float64), outs, innovations)
        return total, g, F, outs, G

    def innovation_covariance(self, x: np.ndarray, F: np.ndarray,
                              lag_s: float | None = None) -> np.ndarray | None:
        """The middle of the innovation sandwich at ``x`` with a window of ``lag_s`` seconds
        (default ``FilterErrorOptions.innovation_lag``; None when that is None): ``F`` with
        each drop's innovation term ``F_nu`` replaced by
        :func:`fit.kalman.innovation_correlation_covariance` of its innovations, from the last
        :meth:`information` pass if that was at ``x``."""
        lag_s = self.options.innovation_lag if lag_s is None else lag_s
        if lag_s is None:
            return None
        last = getattr(self, "_last_pass", None)
        if last is None or not np.array_equal(last[0], x):
            self.information(x)
            last = self._last_pass
        G = np.array(F, dtype=np.float64)
        for d, out, J_nu in zip(self.drops, last[1], last[2]):
            step = float(np.median(np.diff(d.time))) if d.time.size > 1 else 1.0
            lags = max(0, min(int(round(lag_s / step)), d.time.size // 4))
            G_nu, F_nu = innovation_correlation_covariance(J_nu, out.innovations, out.S,
                                                           out.mask, lags)
            G[np.ix_(d.columns, d.columns)] += G_nu - F_nu
        return G

    def physical(self, x: np.ndarray) -> dict:
        from .parameters import apply_physical
        _, vals = apply_physical(self.drops[0].prepared.system, self.specs,
                                 jnp.asarray(np.asarray(x)[:self.n_phys]))
        return {k: float(v) for k, v in vals.items()}

    def physical_jacobian(self, x: np.ndarray) -> np.ndarray:
        from .parameters import apply_physical

        def f(xi):
            _, vals = apply_physical(self.drops[0].prepared.system, self.specs, xi)
            return jnp.stack([vals[s.name] for s in self.specs])
        return np.asarray(jax.jacfwd(f)(jnp.asarray(np.asarray(x)[:self.n_phys])))


# -- the optimiser -------------------------------------------------------------------------------

def _active(x, g, lower, upper) -> np.ndarray:
    """Entries at a bound whose gradient pushes them out of the box."""
    return ((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0))


def _stepped(x, g, F, lower, upper) -> np.ndarray:
    """The entries a Fisher step moves: not :func:`_active`, and informed, ``F_jj (upper -
    lower)^2 >= 1`` where the box is finite. An uninformed entry is a process-noise density
    near zero, where the likelihood is flat in its logarithm: the step ``-g_j / F_jj`` would
    throw it across its box (seen on a turbulent drop: 1.3e4 in the log, the NLL up by
    1557), and it stays where it is until the information comes back."""
    informed = ~(np.diag(F) * (upper - lower) ** 2 < 1.0)     # an infinite box: informed
    return ~_active(x, g, lower, upper) & informed


def fisher_scoring(problem: FilterErrorProblem, x: np.ndarray, *, iterations: int, tol: float,
                   progress=None, lam0: float = 1e-3, fisher_every: int = 4):
    """Levenberg-Marquardt-damped Fisher scoring on the NLL within the parameter bounds.

    The step solves ``(F + lam diag F) dx = -g`` over the entries not held at a bound and
    informed (:func:`_stepped`; Jacobi-scaled, :func:`fit.optimizers.jacobi_scale`), the
    trial point clipped into the box; ``lam`` follows Nielsen's rule on the gain ratio.
    Converged when the undamped step would lower the NLL by less than ``tol`` (``g^T F^-1 g
    / 2``), or two accepted steps in a row lower it by less than ``tol`` and the fresh
    Fisher information predicts less than ``10 tol``.

    The Fisher information (one forward-mode pass per parameter, :meth:`FilterErrorProblem.
    information`) is computed at the start, every ``fisher_every`` accepted steps, after a
    step that put a density at its bound, and before convergence is declared; between those
    the gradient comes from reverse mode (:meth:`FilterErrorProblem.gradient`, a few
    likelihoods' work) and ``F`` is carried by the BFGS update of the step and the change
    of the gradient (skipped where the curvature ``y^T s`` is not positive). The gradient is
    exact at every point, so the optimum is the likelihood's.

    A process-noise density the data do not need shrinks only a few-fold per step (the
    likelihood flattens as it goes to zero), so after each accepted step the densities that
    the step lowered are also tried at their lower bound (together, then one at a time), and
    kept there where that lowers the NLL.

    Returns ``(x, (nll, grad, fisher, outs, G), iterations, converged)``, the state
    from the Fisher information at ``x``."""
    x = problem.clip(np.asarray(x, dtype=np.float64))
    state = problem.information(x)
    value, g, F = state[0], state[1], state[2]
    fresh, since = True, 0
    lam, nu = lam0, 2.0
    small, it, converged = 0, 0, False

    def refresh():
        nonlocal state, value, g, F, fresh, since
        state = problem.information(x)
        value, g, F = state[0], state[1], state[2]
        fresh, since = True, 0

    while it < iterations:
        free, d, As, gs = _scaled_step_system(x, g, F, problem)
        gain = _gain(As, gs)
        if gain < tol:
            if fresh:
                converged = True
                break
            refresh()
            continue
        it += 1
        accepted = False
        for _ in range(12):
            dxf = -d * np.linalg.solve(As + lam * np.eye(As.shape[0]), gs)
            dx = np.zeros_like(x)
            dx[free] = dxf
            x_new = problem.clip(x + dx)
            dx = x_new - x
            predicted = -(g @ dx + 0.5 * dx @ F @ dx)
            v_new = problem.value(x_new)
            if math.isfinite(v_new) and v_new < value:
                rho = min((value - v_new) / max(predicted, 1e-300), 2.0)   # clipped steps
                lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
                nu = 2.0
                accepted = True
                break
            if 0 <= predicted < 0.1 * tol:
                break
            lam *= nu
            nu *= 2.0
        if not accepted:
            if not fresh:            # the carried F may be what failed: the true one
                refresh()
                continue
            converged = gain < 10 * tol
            break
        stepped = x_new
        x_new, v_new = _probe_lower_bounds(problem, x, x_new, v_new)
        small = small + 1 if value - v_new < tol else 0
        x_old, g_old = x, g
        x = x_new
        since += 1
        if since >= fisher_every or not np.array_equal(stepped, x_new):
            refresh()
        else:
            value, g = problem.gradient(x)
            if not math.isfinite(value):
                refresh()
            else:
                fresh = False
                s_, y_ = x - x_old, g - g_old
                ys, Fs = float(y_ @ s_), F @ s_
                sFs = float(s_ @ Fs)
                if ys > 1e-12 * math.sqrt(float(y_ @ y_) * float(s_ @ s_)) and sFs > 0:
                    F = F + np.outer(y_, y_) / ys - np.outer(Fs, Fs) / sFs
                    F = 0.5 * (F + F.T)
        if progress is not None and fresh:
            progress.update({"stage": "filter error", "method": "fisher scoring",
                             "iteration": it, "chi2_per_n": _chi2(state[3]) / problem.n_data,
                             "params": problem.physical(x)})
        if small >= 2:
            # Tiny gains from damped steps are not convergence where the fresh Fisher
            # model still predicts a large one: the damping is what made them tiny.
            if not fresh:
                refresh()
            if _gain(*_scaled_step_system(x, g, F, problem)[2:]) < 10 * tol:
                converged = True
                break
            small = 0
    if not fresh:
        refresh()
    return x, state, it, converged


def _scaled_step_system(x, g, F, problem):
    """``(free, d, As, gs)``: the entries a Fisher step moves (:func:`_stepped`), their
    Jacobi scaling ``d`` (:func:`fit.optimizers.jacobi_scale`), the scaled information
    ``As = D F D`` and gradient ``gs = D g`` over them (:func:`fisher_scoring`)."""
    from .optimizers import jacobi_scale
    free = _stepped(x, g, F, problem.lower, problem.upper)
    Ff = F[np.ix_(free, free)]
    d = jacobi_scale(Ff)
    return free, d, Ff * np.outer(d, d), d * g[free]


def _gain(As: np.ndarray, gs: np.ndarray) -> float:
    """``gs^T As^-1 gs / 2``: the NLL decrease the undamped Fisher step predicts."""
    try:
        return 0.5 * float(gs @ np.linalg.lstsq(As, gs, rcond=1e-13)[0])
    except np.linalg.LinAlgError:
        return math.inf


def _probe_lower_bounds(problem: FilterErrorProblem, x, x_new, v_new):
    """``(x, NLL)``: ``x_new`` with the noise densities its step lowered put at their lower
    bound where that lowers the NLL (:func:`fisher_scoring`): per drop (the densities are
    each drop's own, so a trial runs that drop's filter alone, the drops at once), all its
    lowered densities together, else one at a time."""
    lowered = {k: [j for j in cols if x[j] > x_new[j] > problem.lower[j]]
               for k, cols in enumerate(problem.drop_noise_columns)}
    lowered = {k: cols for k, cols in lowered.items() if cols}
    if not lowered:
        return x_new, v_new
    base = problem.drop_values({k: x_new for k in lowered})
    best = {k: (x_new, base[k]) for k in lowered}
    tries = {k: [cols] + ([[j] for j in cols] if len(cols) > 1 else [])
             for k, cols in lowered.items()}
    while tries:
        trials = {}
        for k in list(tries):
            xk = best[k][0]
            group = []
            while tries[k] and not group:
                group = [j for j in tries[k].pop(0) if xk[j] > problem.lower[j]]
            if not group:
                del tries[k]
                continue
            trial = xk.copy()
            trial[group] = problem.lower[group]
            trials[k] = (trial, group)
        if not trials:
            break
        for k, v in problem.drop_values({k: t for k, (t, _) in trials.items()}).items():
            trial, group = trials[k]
            if math.isfinite(v) and v < best[k][1]:
                best[k] = (trial, v)
                if group == lowered[k]:            # all of them at once: done
                    tries.pop(k, None)
    out = x_new.copy()
    for k, (xk, vk) in best.items():
        out[lowered[k]] = xk[lowered[k]]
        v_new = v_new + (vk - base[k])
    return out, v_new


def _chi2(outs) -> float:
    """``sum_k nu_k^T S_k^-1 nu_k`` over the drops' filter outputs."""
    total = 0.0
    for o in outs:
        total += float(np.einsum("km,km->", o.innovations,
                                 np.linalg.solve(o.S, o.innovations[..., None])[..., 0]))
    return total


# -- the result ----------------------------------------------------------------------------------

@dataclass
class FilterErrorResult(FitResult):
    """A :class:`fit.FitResult` of the filter-error method. ``cost`` is
    ``sum_k nu_k^T S_k^-1 nu_k`` (the normalised innovations' chi2; ``chi2_per_n`` ~ 1 when
    the filter's covariances are right); each :class:`fit.DropFit`'s ``predicted`` are the
    one-step predictions ``h(x_k^-)`` and its ``residuals`` the innovations.

    Extra attributes:
        method: ``"filter_error"``.
        nll: the negative log-likelihood at the estimate.
        process_noise: per drop, group -> ``{"value", "std", "units", "states"}`` (the
            density and its standard deviation; ``std`` NaN at a bound).
        nuisance: per drop, label -> ``{"value", "std"}`` of the other fitted entries (wind,
            gyro bias, sigma log-scales).
        whiteness: per drop, channel -> ``{"lag1", "ljung_box", "p_value", "mean", "std",
            "n"}`` of the normalised innovations (:func:`fit.kalman.whiteness`), and
            ``"lags"``.
        filtered: per drop, the (N, 13) filtered states ((N, 19) with the Markov force: the
            force, N and N m, body axes, in columns 13-18; (N, 25) with ``"markov2"``, the
            auxiliary force in the last six), N the filter's grid
            (``DropFit.time``; the inertial unit averaged onto it, :func:`average_imu`).
        covariance_method: ``"larger"``, ``"robust"`` or ``"fisher"``: what the ``std``,
            ``covariance`` and the nuisance's ``std`` are (``FilterErrorOptions.covariance``).
        std_fisher, std_robust: name -> standard deviation of each physical parameter from
            ``F^-1`` and from the sandwich ``F^-1 G F^-1``.
        std_innovation: the same from the innovation sandwich (``FilterErrorOptions
            innovation_lag``; empty when it is None).
    """

    method: str = "filter_error"
    nll: float = math.nan
    covariance_method: str = "larger"
    std_fisher: dict = field(default_factory=dict)
    std_robust: dict = field(default_factory=dict)
    std_innovation: dict = field(default_factory=dict)
    process_noise: list = field(default_factory=list)
    nuisance: list = field(default_factory=list)
    whiteness: list = field(default_factory=list)
    filtered: list = field(default_factory=list)

    def to_json(self) -> dict:
        """:meth:`fit.FitResult.to_json` with ``method``, ``nll``, ``process_noise``,
        ``nuisance`` and ``whiteness``."""
        from paradyn_jax.io import json_safe
        out = super().to_json()
        out.update(json_safe({"method": self.method, "nll": self.nll,
                              "covariance_method": self.covariance_method,
                              "std_fisher": self.std_fisher, "std_robust": self.std_robust,
                              "std_innovation": self.std_innovation,
                              "process_noise": self.process_noise,
                              "nuisance": self.nuisance, "whiteness": self.whiteness}))
        return out

    def summary(self) -> str:
        """:meth:`fit.FitResult.summary` with the process noise and the whiteness of each
        drop."""
        lines = [self._header(), super().summary()]
        for d, noise, nuis, white in zip(self.drops, self.process_noise, self.nuisance,
                                         self.whiteness):
            extra = ""
            if "force_time" in nuis:
                extra = f", correlation time {nuis['force_time']['value']:.3g} s"
            lines.append(f"  {d.label}: process noise " + ", ".join(
                f"{g} {v['value']:.3g} {v['units']}" for g, v in noise.items()) + extra)
            lags = white.get("lags", 10)
            chans = [(k, v) for k, v in white.items() if k != "lags"]
            if chans:
                stds = [v["std"] for _, v in chans]
                k1, v1 = max(chans, key=lambda kv: abs(kv[1]["lag1"])
                             if math.isfinite(kv[1]["lag1"]) else 0.0)
                lines.append(
                    f"  {d.label}: normalised innovations: std {min(stds):.3g} to "
                    f"{max(stds):.3g}, largest lag-1 autocorrelation {v1['lag1']:+.2f} ({k1}), "
                    f"Ljung-Box({lags}) p min {min(v['p_value'] for _, v in chans):.2g}")
        return "\n".join(lines)

    def _header(self) -> str:
        ratio = ", ".join(f"{k} {self.std_robust.get(k, math.nan) / v:.2g}"
                          for k, v in self.std_fisher.items() if v and v > 0)
        innovation = ", ".join(f"{k} {self.std_innovation[k] / v:.2g}"
                               for k, v in self.std_fisher.items()
                               if v and v > 0 and k in self.std_innovation)
        return (f"  filter-error method (EKF innovations, process noise estimated): "
                f"NLL = {self.nll:.6g}; sigma from the {self.covariance_method} covariance"
                + (f" (sandwich / Fisher sigma: {ratio})" if ratio else "")
                + (f" (innovation sandwich / Fisher sigma: {innovation})" if innovation
                   else ""))


def identify_filter_error(drops: Iterable, free: Sequence[str] | str = ("mu11", "mu33"), *,
                          options=None, guess: Mapping[str, float] | None = None,
                          signals: Iterable[str] | None = None,
                          sigma: Mapping[str, Any] | None = None,
                          labels: Sequence[str] | None = None,
                          progress: bool | Callable[[dict], None] = False
                          ) -> FilterErrorResult:
    """Identify shared physical parameters by the filter-error method (module docstring).

    Args:
        drops, free, guess, signals, sigma, labels, progress: as :func:`fit.identify`.
        options: a :class:`fit.FitOptions` (its ``wind``, ``gyro_bias`` and ``accel_bias``
            are read, and its ``filter_error`` settings, a :class:`FilterErrorOptions`; the
            horizon, scan, initial-state and output-error optimiser settings do not apply)
            or a :class:`FilterErrorOptions`.

    Returns:
        :class:`FilterErrorResult`.

    Raises:
        FitError: as :func:`fit.identify`; ``accel`` asked for.
    """
    from .progress import FitProgress
    t_start = _time.perf_counter()
    wind, biases, fe = False, BIASED_SIGNALS, None
    if isinstance(options, FilterErrorOptions):
        fe = options
    elif options is not None:
        wind = bool(getattr(options, "wind", False))
        biases = tuple(n for n in BIASED_SIGNALS if getattr(options, f"{n}_bias", True))
        fe = getattr(options, "filter_error", None)
    fe = fe or FilterErrorOptions()
    if isinstance(free, str):
        free = [f.strip() for f in free.split(",") if f.strip()]
    problem = FilterErrorProblem(list(drops), free, guess=guess, signals=signals, sigma=sigma,
                                 labels=labels, wind=wind, biases=biases, options=fe)
    prog = FitProgress(progress)
    if fe.fisher_every > 1:          # otherwise the reverse-mode gradient is never called
        problem.compile_gradient_in_background()
    t0 = _time.perf_counter()
    problem.value(problem.x0)
    compile_seconds = _time.perf_counter() - t0
    prog.start("filter error", fe.iterations)
    x, state, iterations, converged = fisher_scoring(problem, problem.x0,
                                                     iterations=fe.iterations, tol=fe.tol,
                                                     progress=prog,
                                                     fisher_every=fe.fisher_every)
    prog.close()
    return _result(problem, x, state, iterations, converged,
                   seconds=_time.perf_counter() - t_start, compile_seconds=compile_seconds)


def score_window(score_lag: float | str, scores: np.ndarray, time: np.ndarray,
                 n_phys: int) -> int:
    """The Bartlett window, in samples, of one drop's score covariance
    (:func:`fit.kalman.score_covariance`): ``score_lag`` seconds over the drop's median
    sample step, or with ``"auto"`` :func:`fit.kalman.andrews_lags` of the physical
    parameters' scores (the first ``n_phys`` columns of ``scores``); at most a tenth of the
    record."""
    if score_lag == "auto":
        lags = andrews_lags(scores[:, :n_phys])
    else:
        step = float(np.median(np.diff(time))) if time.size > 1 else 1.0
        lags = int(round(float(score_lag) / step))
    return max(0, min(lags, time.size // 10))


def reported_covariance(method: str, C_fisher: np.ndarray, C_robust: np.ndarray,
                        C_innovation: np.ndarray | None = None) -> np.ndarray:
    """The covariance a result reports (``FilterErrorOptions.covariance``): ``"fisher"``
    ``F^-1``, ``"robust"`` the sandwich, or ``"larger"``: per entry the largest standard
    deviation of ``F^-1``, the sandwich and (where given) the innovation sandwich, with the
    correlations of ``F^-1``."""
    if method == "fisher":
        return C_fisher
    if method == "robust":
        return C_robust
    factor = np.ones(C_fisher.shape[0])
    for C in (C_robust, C_innovation):
        if C is None:
            continue
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.sqrt(np.diag(C) / np.diag(C_fisher))
        factor = np.maximum(factor, np.where(np.isfinite(ratio), ratio, 1.0))
    return C_fisher * np.outer(factor, factor)


def _covariance(problem: FilterErrorProblem, x, g, F, G=None):
    """``(C, held)``, or with the score covariance ``G`` ``(C, held, C_robust)``: the
    covariance ``F^-1`` and the sandwich ``F^-1 G F^-1`` over the entries not at a bound (NaN
    rows for the held ones), in internal coordinates."""
    from .optimizers import jacobi_scale
    held = (x <= problem.lower) | (x >= problem.upper)
    free = ~held
    Ff = F[np.ix_(free, free)]
    d = jacobi_scale(Ff)
    As = Ff * np.outer(d, d)
    w, V = np.linalg.eigh(As)
    C = np.full_like(F, np.nan)
    C_robust = np.full_like(F, np.nan)
    if w[0] > w[-1] * 1e-15 and w[0] > 0:
        Cf = (V / w) @ V.T * np.outer(d, d)
        C[np.ix_(free, free)] = Cf
        if G is not None:
            C_robust[np.ix_(free, free)] = Cf @ G[np.ix_(free, free)] @ Cf
    if G is None:
        return C, held
    return C, held, C_robust


def _result(problem: FilterErrorProblem, x, state, iterations, converged, *, seconds,
            compile_seconds) -> FilterErrorResult:
    from .parameters import parameter_scale
    from .statistics import (COND_LIMIT, REL_STD_LIMIT, WEAK_REL_STD, combination_text,
                             least_determined, nrmse_fit, poorly_determined_warning,
                             std_and_correlation)
    from .statistics import whiteness as residual_whiteness
    nll, g, F, outs, G = state
    P = problem.n_phys
    C_fisher, _, C_robust = _covariance(problem, x, g, F, G)
    G_innovation = problem.innovation_covariance(x, F)
    C_innovation = (None if G_innovation is None
                    else _covariance(problem, x, g, F, G_innovation)[2])
    C = reported_covariance(problem.options.covariance, C_fisher, C_robust, C_innovation)
    values = problem.physical(x)
    D = problem.physical_jacobian(x)
    C_int = C_fisher[:P, :P]
    std_both = {"innovation": {}}
    for key, Cx in (("fisher", C_fisher), ("robust", C_robust), ("innovation", C_innovation)):
        if Cx is None:
            continue
        Cq = D @ Cx[:P, :P] @ D.T
        std_both[key] = {k: float(math.sqrt(v)) if v >= 0 else math.nan
                         for k, v in zip(problem.names, np.diag(Cq))}
    if np.all(np.isfinite(C_int)):
        Cp = D @ C[:P, :P] @ D.T
        std, corr = std_and_correlation(Cp)
        scale = np.array([parameter_scale(s, values[s.name]) for s in problem.specs])
        Sn = np.linalg.inv(C_int) * np.outer(scale, scale)
        eig, cond, worst, weak = least_determined(Sn)
    else:
        Cp = np.full((P, P), np.nan)
        std = np.full(P, np.nan)
        corr = np.full((P, P), np.nan)
        cond = worst = math.inf
        eig, weak = np.full(P, np.nan), np.full(P, np.nan)
    identifiable = cond <= COND_LIMIT and worst <= REL_STD_LIMIT
    chi2 = _chi2(outs)
    n = problem.n_data
    ok_all = all(math.isfinite(float(o.nll)) for o in outs)
    fits, noise, nuis, white, filtered = [], [], [], [], []
    warnings = []
    for k, (d, o) in enumerate(zip(problem.drops, outs)):
        p, lay = d.prepared, d.layout
        b = lay.blocks()
        z = problem.local(x, k)
        Cz = C[np.ix_(d.columns, d.columns)]
        chans = channels(lay.names)
        mask = np.asarray(o.mask, bool)
        nu = np.asarray(o.innovations)
        z_norm = np.where(mask, nu / np.sqrt(np.diagonal(np.asarray(o.S), axis1=1, axis2=2)),
                          np.nan)                          # normalised innovations
        chi2_k = float(np.einsum("km,km->", nu, np.linalg.solve(o.S, nu[..., None])[..., 0]))
        measured, predicted, resid, rms, pct, white_r = {}, {}, {}, {}, {}, {}
        start = 0
        for name in lay.names:
            c = len(channels([name]))
            sl = slice(start, start + c)
            start += c
            y = d.values[name]
            r = np.where(mask[:, sl], nu[:, sl], np.nan)
            yhat = np.asarray(o.y_pred)[:, sl]
            if name in lay.biased:
                yhat = yhat + z[b[f"{name}_bias"]]
            zn = z_norm[:, sl]
            if y.ndim == 1:
                r, yhat, zn = r[:, 0], yhat[:, 0], zn[:, 0]
            measured[name], predicted[name], resid[name] = y, yhat, r
            white_r[name] = residual_whiteness(zn)
            fin = np.isfinite(r)
            rms[name] = float(np.sqrt(np.mean(r[fin] ** 2))) if fin.any() else math.nan
            pct[name] = nrmse_fit(y, r)
        wind_ned = (z[b["wind"]] if lay.wind else np.asarray(p.system.wind_ned, np.float64))
        noise_k = {}
        for gi, (gname, idx) in enumerate(lay.groups):
            j = b["noise"].start + gi
            v = math.exp(z[j])
            s_log = math.sqrt(Cz[j, j]) if np.isfinite(Cz[j, j]) else math.nan
            noise_k[gname] = {"value": v, "std": v * s_log,
                              "units": noise_units(lay.noise_model, idx[0]),
                              "components": [(FORCE_NAMES if lay.noise_model != "state"
                                              else ERROR_STATE_NAMES)[i] for i in idx]}
        nuis_k = {}
        for j in range(b["noise"].stop, lay.size):
            s = math.sqrt(Cz[j, j]) if np.isfinite(Cz[j, j]) else math.nan
            if j in range(b["force_time"].start, b["force_time"].stop):
                v = math.exp(z[j])     # a log coordinate
                nuis_k[d.labels[j]] = {"value": v, "std": v * s, "units": "s"}
            else:
                label = d.labels[j]
                units = ("m/s" if label.startswith("wind") else
                         KNOWN_SIGNALS[label.split("_bias")[0]][1] if "_bias_" in label
                         else "")
                nuis_k[label] = {"value": float(z[j]), "std": s, "units": units}
        w = whiteness(nu, np.asarray(o.S), mask)
        white_k = {channel_label(ch): {key: float(w[key][i]) for key in
                                       ("lag1", "ljung_box", "p_value", "mean", "std")}
                   | {"n": int(w["n"][i])} for i, ch in enumerate(chans)}
        white_k["lags"] = int(w["lags"])
        if lay.noise_model in MARKOV_ORDERS:
            j = b["force_time"].start
            if z[j] <= d.lower[j]:
                warnings.append(f"{p.label}: the random force's correlation time is at its "
                                f"lower bound ({math.exp(z[j]):.3g} s, two integration steps): "
                                f"the force looks white at this sample rate; "
                                f"noise_model='force' models that better")
        notes = list(p.notes) + [
            "filter-error method: predicted = one-step predictions, residuals = innovations"]
        fits.append(DropFit(label=p.label, file=p.file, names=lay.names, rms=rms,
                            fit_percent=pct, chi2=chi2_k, n=int(mask.sum()),
                            initial_state=np.asarray(o.x_filt[0][:13]),
                            initial_from=p.initial_from, wind_ned=np.asarray(wind_ned),
                            wind_fitted=lay.wind, time=d.time, measured=measured,
                            predicted=predicted, residuals=resid,
                            sigma={nm: p.sigma[nm].tolist() if p.sigma[nm].size > 1
                                   else float(p.sigma[nm][0]) for nm in lay.names},
                            ok=bool(math.isfinite(float(o.nll))), notes=notes,
                            whiteness=white_r, nuisance=nuis_k))
        bad = fits[-1].not_white()
        if bad:
            warnings.append(f"{p.label}: innovations not white (lag-1 autocorrelation "
                            f"{', '.join(f'{n} {a:.2f}' for n, a in bad)}): model error, or "
                            f"a noise model that misses the turbulence's spectrum")
        noise.append(noise_k)
        nuis.append(nuis_k)
        white.append(white_k)
        filtered.append(np.asarray(o.x_filt))
    if not ok_all:
        warnings.insert(0, "the filter fails on some drop at the estimate")
    weak_text = combination_text(problem.names, weak)
    if not identifiable:
        warnings.append(f"not identifiable: the free set {', '.join(problem.names)} "
                        f"(Fisher-information condition number {cond:.3g}, worst relative "
                        f"standard deviation {worst:.3g}"
                        + (f", along {weak_text}" if weak_text and P > 1 else "") + ")")
    elif worst > WEAK_REL_STD and P > 1:
        # On turbulent drops mu11 and mu33 can rise together (the inertia trading against
        # the random force's density): an estimate on that ridge is no estimate.
        warnings.append(poorly_determined_warning(weak_text, worst))
    if not converged:
        warnings.append("the Fisher-scoring iteration did not converge")
    names = problem.names
    return FilterErrorResult(
        names=list(names), values={k: values[k] for k in names},
        std={k: float(s) for k, s in zip(names, std)}, covariance=Cp, correlation=corr,
        guess=dict(problem.guess), cost=chi2, n=n, n_parameters=problem.n_x,
        chi2_per_n=chi2 / max(n, 1), reduced_chi2=chi2 / max(n - problem.n_x, 1),
        condition_number=cond, identifiable=identifiable,
        eigenvalues=[float(e) for e in eig],
        weak_direction={k: float(c) for k, c in zip(names, weak)},
        weak_combination=weak_text, weak_rel_std=worst,
        converged=bool(converged and ok_all), warnings=warnings, drops=fits,
        model_error=bool(any(d.not_white() for d in fits)
                         or not 0.5 < chi2 / max(n, 1) < 2.0),
        stages=[{"method": "filter_error", "iterations": int(iterations),
                 "evaluations": problem.evaluations, "nll": float(nll), "chi2": chi2,
                 "chi2_per_n": chi2 / max(n, 1), "parameters": values, "seconds": seconds}],
        starts=[], scan=[], tried=[], evaluations=problem.evaluations, seconds=seconds,
        compile_seconds=compile_seconds, x=x, nll=float(nll), process_noise=noise,
        nuisance=nuis, whiteness=white, filtered=filtered,
        covariance_method=problem.options.covariance, std_fisher=std_both["fisher"],
        std_robust=std_both["robust"], std_innovation=std_both["innovation"])
