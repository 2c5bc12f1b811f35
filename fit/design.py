"""Which drop to fly next: the expected information of candidate drops (D-optimal design).

From a current estimate ``theta`` of the free physical parameters and its covariance
``C_0`` (a fit's result, or a prior), each candidate drop (release pitch and roll, release
rates, duration, sensors) is simulated at ``theta`` and its Fisher information computed
exactly as the fit computes it (:meth:`fit.problem.Problem.evaluate`: ``F = J^T J`` of the
sigma-normalised residuals, by forward-mode derivatives through the solve), with the drop's
own nuisance parameters (initial state, wind, sensor biases: whatever a fit of that drop
would estimate) marginalised out: ``S = F_pp - F_pn F_nn^-1 F_np``, mapped to physical
coordinates. The covariance after flying it is ``C_1 = (C_0^-1 + S)^-1``; candidates are
ranked by ``det C_1 / det C_0`` (D-optimality: the volume of the uncertainty ellipsoid), the
smallest first. The expected standard deviations ``sqrt(diag C_1)`` are reported beside.

The information of a drop does not depend on its noise, only on where the parameters move
the measured signals and on the signals' sigmas, so a candidate is simulated without noise.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np

from .errors import FitError

#: Sensor sets a candidate may carry (names of :data:`fit.signals.KNOWN_SIGNALS`).
SENSOR_SETS = {
    "attitude": ("theta", "phi", "psi", "p", "q", "r"),
    "attitude_gps": ("theta", "phi", "psi", "p", "q", "r", "pos_ned", "vel_ned"),
    "imu_gps": ("gyro", "accel", "pos_ned", "vel_ned"),
}


@dataclass(frozen=True)
class Candidate:
    """One drop that could be flown.

    Attributes:
        theta0_deg, phi0_deg: release pitch and roll, deg (docs/model.md section 9).
        omega_B: release body rates (p, q, r), rad/s.
        t1: duration, s; rate: sample rate, Hz.
        sensors: a :data:`SENSOR_SETS` name or a tuple of signal names.
    """

    theta0_deg: float = 30.0
    phi0_deg: float = 0.0
    omega_B: tuple = (0.0, 0.0, 0.0)
    t1: float = 20.0
    rate: float = 50.0
    sensors: str | tuple = "attitude"

    @property
    def signals(self) -> tuple:
        if isinstance(self.sensors, str):
            try:
                return SENSOR_SETS[self.sensors]
            except KeyError:
                raise FitError(f"sensors {self.sensors!r}: unknown set (known: "
                               f"{', '.join(SENSOR_SETS)}) or give signal names") from None
        return tuple(self.sensors)

    def label(self) -> str:
        rates = "" if not any(self.omega_B) else \
            f", rates {', '.join(f'{w:g}' for w in self.omega_B)} rad/s"
        sensors = self.sensors if isinstance(self.sensors, str) else ",".join(self.sensors)
        return (f"pitch {self.theta0_deg:g} deg, roll {self.phi0_deg:g} deg{rates}, "
                f"{self.t1:g} s at {self.rate:g} Hz, {sensors}")


def candidate_grid(theta0_deg: Iterable[float] = (10.0, 20.0, 30.0, 45.0, 60.0),
                   phi0_deg: Iterable[float] = (0.0, 20.0),
                   omega_B: Iterable[Sequence[float]] = ((0.0, 0.0, 0.0),),
                   t1: float = 20.0, rate: float = 50.0,
                   sensors: Iterable[str | tuple] = ("attitude",)) -> list[Candidate]:
    """Every combination of the given release pitches, rolls, rates and sensor sets."""
    return [Candidate(float(th), float(ph), tuple(float(w) for w in om), float(t1),
                      float(rate), s)
            for th, ph, om, s in itertools.product(theta0_deg, phi0_deg, omega_B, sensors)]


@dataclass
class DesignResult:
    """The candidates ranked by the D-criterion (smallest ``det_ratio`` first).

    Attributes:
        names: the free parameters; prior_std: their standard deviations now.
        ranked: per candidate, a dict ``candidate`` (:class:`Candidate`), ``label``,
            ``det_ratio`` (``det C_1 / det C_0``), ``log_det_ratio``, ``std`` (expected
            standard deviations after the drop, name -> value), ``information`` (the
            marginalised Fisher information of the drop alone, physical coordinates).
    """

    names: list
    prior_std: dict
    ranked: list = field(default_factory=list)

    @property
    def best(self) -> dict:
        return self.ranked[0]

    def summary(self) -> str:
        head = "  ".join(f"{'sigma ' + n:>12s}" for n in self.names)
        lines = ["candidate drops ranked by the expected shrink of the covariance "
                 "(D-optimal: det C_after / det C_now, smaller is better)",
                 f"{'now':62s} {'':>10s}  " + "  ".join(
                     f"{self.prior_std[n]:12.4g}" for n in self.names),
                 f"{'rank  candidate':62s} {'det ratio':>10s}  {head}"]
        for i, r in enumerate(self.ranked, 1):
            stds = "  ".join(f"{r['std'][n]:12.4g}" for n in self.names)
            lines.append(f"{i:4d}  {r['label']:56s} {r['det_ratio']:10.3g}  {stds}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        from paradyn_jax.io import json_safe
        return json_safe({
            "names": self.names, "prior_std": self.prior_std,
            "ranked": [{"candidate": vars(r["candidate"]) | {"signals": list(
                r["candidate"].signals)}, "label": r["label"], "det_ratio": r["det_ratio"],
                "log_det_ratio": r["log_det_ratio"], "std": r["std"],
                "information": np.asarray(r["information"]).tolist()} for r in self.ranked]})


def _prior_covariance(names, std: Mapping[str, float] | None, covariance) -> np.ndarray:
    if covariance is not None:
        C = np.asarray(covariance, float)
        if C.shape != (len(names), len(names)) or not np.all(np.isfinite(C)):
            raise FitError(f"covariance: must be a finite ({len(names)}, {len(names)}) matrix "
                           f"over {', '.join(names)}")
    else:
        if std is None or any(n not in std for n in names):
            raise FitError(f"std: give the current standard deviation of every free "
                           f"parameter ({', '.join(names)}), or a covariance")
        C = np.diag([float(std[n]) ** 2 for n in names])
    try:
        np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        raise FitError("covariance: must be positive definite") from None
    return C


def drop_information(config: Mapping, estimate: Mapping[str, float], names: Sequence[str],
                     candidate: Candidate, *, sigma: Mapping | None = None,
                     wind: bool = False, solver_config=None) -> np.ndarray:
    """The Fisher information (P, P), physical coordinates, that a fit of ``names`` would get
    from flying ``candidate`` with the system ``config`` at the parameter values
    ``estimate``; the drop's nuisance parameters marginalised (module docstring)."""
    from paradyn_jax.solver_config import FIT

    from .problem import Problem
    from .synth import synthesize

    truth = _config_at(config, estimate)
    noise = {s: 0.0 for s in candidate.signals}
    drop = synthesize(truth, t1=candidate.t1, rate=candidate.rate,
                      theta0_deg=candidate.theta0_deg, phi0_deg=candidate.phi0_deg,
                      omega_B=candidate.omega_B, signals=candidate.signals, sigma=noise,
                      include_initial_state=False, seed=0,
                      **({"gyro_bias": (0.0, 0.0, 0.0)} if "gyro" in candidate.signals else {}),
                      **({"accel_bias": (0.0, 0.0, 0.0)} if "accel" in candidate.signals
                         else {}))
    from .signals import DEFAULT_SIGMA
    sig = {s: DEFAULT_SIGMA[s] for s in candidate.signals}
    sig.update({k: v for k, v in (sigma or {}).items() if k in sig})
    problem = Problem([drop], list(names), guess=dict(estimate), sigma=sig, wind=wind,
                      config=solver_config or FIT)
    x = problem.x0
    out = problem.evaluate(x)
    used = np.asarray(out["used"], bool)
    J = problem.jacobian(out)[used]
    F = J.T @ J
    P = problem.n_phys
    Fpp, Fpn, Fnn = F[:P, :P], F[:P, P:], F[P:, P:]
    if Fnn.size:
        S = Fpp - Fpn @ np.linalg.lstsq(Fnn, Fpn.T, rcond=None)[0]
    else:
        S = Fpp
    # Internal to physical coordinates: phys = g(xi), F_phys = D^-T S D^-1.
    D = problem.physical_jacobian(x)
    Dinv = np.linalg.inv(D)
    S_phys = Dinv.T @ S @ Dinv
    return 0.5 * (S_phys + S_phys.T)


def design(config: Mapping, estimate: Mapping[str, float], *,
           std: Mapping[str, float] | None = None, covariance=None,
           candidates: Sequence[Candidate] | None = None, sigma: Mapping | None = None,
           wind: bool = False, solver_config=None, progress: bool = False) -> DesignResult:
    """Rank candidate drops by how much each would shrink the covariance of the estimate.

    Args:
        config: the system configuration (docs/model.md section 8), a dict or a JSON path.
        estimate: name -> current value of every free physical parameter (these names are
            the free set).
        std: name -> current standard deviation (an uncorrelated prior), or ``covariance``:
            the (P, P) covariance over ``estimate``'s names, in that order (a fit's
            ``FitResult.cov``).
        candidates: the drops to compare (default :func:`candidate_grid`).
        sigma: name -> 1-sigma noise of the candidates' signals (default
            :data:`fit.signals.DEFAULT_SIGMA`).
        wind: the candidate fits also estimate a steady wind.

    Returns:
        :class:`DesignResult`.
    """
    import json
    import os

    from paradyn_jax.progress import ProgressBar

    if isinstance(config, (str, os.PathLike)):
        with open(config, encoding="utf-8") as f:
            config = json.load(f)
    names = list(estimate)
    if not names:
        raise FitError("estimate: give the current value of at least one free parameter")
    C0 = _prior_covariance(names, std, covariance)
    I0 = np.linalg.inv(C0)
    _, logdet0 = np.linalg.slogdet(C0)
    candidates = list(candidates) if candidates is not None else candidate_grid()
    if not candidates:
        raise FitError("candidates: none given")
    rows = []
    with ProgressBar(len(candidates), enabled=progress, unit="candidate",
                     desc="design") as bar:
        for c in candidates:
            S = drop_information(config, estimate, names, c, sigma=sigma, wind=wind,
                                 solver_config=solver_config)
            C1 = np.linalg.inv(I0 + S)
            _, logdet1 = np.linalg.slogdet(C1)
            rows.append({"candidate": c, "label": c.label(),
                         "log_det_ratio": float(logdet1 - logdet0),
                         "det_ratio": float(math.exp(logdet1 - logdet0)),
                         "std": {n: float(math.sqrt(max(C1[i, i], 0.0)))
                                 for i, n in enumerate(names)},
                         "information": S})
            bar.update(1)
    rows.sort(key=lambda r: r["log_det_ratio"])
    return DesignResult(names=names,
                        prior_std={n: float(math.sqrt(C0[i, i])) for i, n in enumerate(names)},
                        ranked=rows)


def _config_at(config: Mapping, estimate: Mapping[str, float]) -> dict:
    """The configuration with the estimate's values (added mass and canopy numbers)."""
    import copy

    from paradyn_jax.config import load_system, to_config
    from paradyn_jax.system import replace

    system = replace(load_system(config), **{k: float(v) for k, v in estimate.items()})
    out = to_config(system, name=str(config.get("name", "")))
    return copy.deepcopy(out)
