"""How a trajectory is integrated: one immutable object, passed whole.

:class:`SolverConfig` holds the solver, diffrax's PID step-size controller (tolerances and
gains), the step limit, the first step and the adjoint, as diffrax's ``diffeqsolve`` takes
them. :func:`paradyn_jax.simulate`, :func:`paradyn_jax.assess`, :func:`paradyn_jax.sweep` (on
this machine or a Dask cluster), the sweep file's recorded settings, the fit and every command
line take one; the same configuration gives the same solve everywhere.

Each use has one default, defined here and nowhere else:

=====================  =======  =======  ==========  =========  ===========================
default                rtol     atol     controller  max_steps  used by
=====================  =======  =======  ==========  =========  ===========================
:data:`TRAJECTORY`     1e-8     1e-10    I (0, 1)    200 000    simulate, assess, table1,
                                                                stability, demo trajectories
:data:`SWEEP`          1e-6     1e-8     PI (0.4,    100 000    sweep (throughput; metrics
                                         0.3)                   to ~1e-4, benchmarks/)
:data:`FIT`            1e-6     1e-8     I (0, 1)    20 000     fit.identify, paradyn-fit
:data:`REFERENCE`      1e-10    1e-12    I (0, 1)    1 000 000  synthetic drops (the truth)
=====================  =======  =======  ==========  =========  ===========================

:data:`SWEEP` uses Dopri5, the others Tsit5: at a sweep's tolerances Dopri5 takes about a
tenth fewer steps on this model (588 against 663 a 60 s descent) with errors of the damping
ratio and period against a tight reference no larger at the 90th percentile and the largest
(benchmarks/README.md). All use ``dt0=None`` (diffeqsolve's first step: 0.01 s for this
model, see :func:`paradyn_jax.runge_kutta.first_step`) and diffrax's
``RecursiveCheckpointAdjoint``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Callable, Mapping

import equinox as eqx

from .errors import ParadynError, positive_number

if TYPE_CHECKING:  # the annotations only
    import diffrax

# diffrax is imported where a solver or controller is built, not on import: a command line
# that reads a stored program back (paradyn_jax.exported) never needs it.

#: The names of the explicit Runge-Kutta solvers (``SolverConfig(solver="dopri5")``);
#: :data:`SOLVERS` maps them to diffrax's classes.
SOLVER_NAMES = ("tsit5", "dopri5", "dopri8", "heun", "bosh3")

#: The names :meth:`SolverConfig.replace` (and the legacy keywords) accept.
SETTINGS = ("solver", "rtol", "atol", "pcoeff", "icoeff", "max_steps", "dt0", "adjoint")

#: The settings of each use's default configuration (docs/interface.md), as plain values;
#: :data:`TRAJECTORY`, :data:`SWEEP`, :data:`FIT` and :data:`REFERENCE` are built from them.
DEFAULT_SETTINGS = {
    # Trajectories, the Table 1 assessment and the stability studies.
    "TRAJECTORY": dict(solver="tsit5", rtol=1e-8, atol=1e-10, pcoeff=0.0, icoeff=1.0,
                       max_steps=200_000, dt0=None),
    # Sweeps: looser tolerances and a PI controller for throughput.
    "SWEEP": dict(solver="dopri5", rtol=1e-6, atol=1e-8, pcoeff=0.4, icoeff=0.3,
                  max_steps=100_000, dt0=None),
    # The fit's simulations (every evaluation of the residuals).
    "FIT": dict(solver="tsit5", rtol=1e-6, atol=1e-8, pcoeff=0.0, icoeff=1.0,
                max_steps=20_000, dt0=None),
    # Reference solves: synthetic drop tests, convergence references.
    "REFERENCE": dict(solver="tsit5", rtol=1e-10, atol=1e-12, pcoeff=0.0, icoeff=1.0,
                      max_steps=1_000_000, dt0=None),
    # The shooting of periodic orbits (paradyn_jax.stability.periodic.SHOOTING).
    "SHOOTING": dict(solver="tsit5", rtol=1e-10, atol=1e-12, pcoeff=0.0, icoeff=1.0,
                     max_steps=100_000, dt0=None),
}


def _solver_classes() -> dict:
    import diffrax

    return {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8,
            "heun": diffrax.Heun, "bosh3": diffrax.Bosh3}


def make_solver(solver) -> diffrax.AbstractSolver:
    """A diffrax solver from a name in :data:`SOLVER_NAMES` or an instance (returned as is)."""
    import diffrax

    if isinstance(solver, str):
        try:
            return _solver_classes()[solver.lower()]()
        except KeyError:
            raise ParadynError(f"solver: must be one of {', '.join(SOLVER_NAMES)}, "
                               f"got {solver!r}") from None
    if not isinstance(solver, diffrax.AbstractSolver):
        raise ParadynError(f"solver: must be a name ({', '.join(SOLVER_NAMES)}) or a diffrax "
                           f"solver, got {type(solver).__name__}")
    return solver


def solver_name(solver: diffrax.AbstractSolver) -> str:
    """The :data:`SOLVER_NAMES` name of a solver instance (its class name if it has none)."""
    for name, cls in _solver_classes().items():
        if type(solver) is cls:
            return name
    return type(solver).__name__


def _checked_numbers(values: Mapping, label: Callable[[str], str] = str) -> dict:
    """The numeric settings among ``values`` checked (the one rule of every front end):
    ``rtol``, ``atol``, ``dt0`` finite and > 0, ``pcoeff``, ``icoeff`` finite, ``max_steps``
    a whole number >= 1. Refusals name ``label(setting)``."""
    out = dict(values)
    for name in ("rtol", "atol"):
        if name in out:
            out[name] = positive_number(label(name), out[name])
    for name in ("pcoeff", "icoeff"):
        if name in out:
            v = float(out[name])
            if not math.isfinite(v):
                raise ParadynError(f"{label(name)}: must be finite, got {out[name]!r}")
            out[name] = v
    if "max_steps" in out:
        m = out["max_steps"]
        if isinstance(m, bool) or int(m) != m or int(m) < 1:
            raise ParadynError(f"{label('max_steps')}: must be a whole number >= 1, got {m!r}")
        out["max_steps"] = int(m)
    if out.get("dt0") is not None:
        out["dt0"] = positive_number(label("dt0"), out["dt0"])
    return out


def check_record(record: Mapping, label: Callable[[str], str] = str) -> dict:
    """A plain settings ``record`` (the form of :meth:`SolverConfig.to_record`) checked without
    building any diffrax object, with the refusals of :class:`SolverConfig`, each naming
    ``label(setting)`` (a command line passes its flags' spelling). Returns the checked copy:
    :meth:`SolverConfig.from_record` of it is the configuration."""
    unknown = sorted(set(record) - set(SETTINGS))
    if unknown:
        raise ParadynError(f"{label(unknown[0])}: not a solver setting (known: "
                           f"{', '.join(SETTINGS)})")
    rec = _checked_numbers(record, label)
    solver = rec.get("solver", "tsit5")
    if not isinstance(solver, str) or solver.lower() not in SOLVER_NAMES:
        raise ParadynError(f"{label('solver')}: must be one of {', '.join(SOLVER_NAMES)}, "
                           f"got {solver!r}")
    rec["solver"] = solver.lower()
    return rec


class SolverConfig(eqx.Module):
    """The integration settings of a solve (diffrax's ``diffeqsolve`` arguments, passed whole).

    Build one by keyword; ``solver`` may be a name (``"tsit5"``, ``"dopri5"``, ``"dopri8"``...)
    or a diffrax solver, and ``rtol``/``atol``/``pcoeff``/``icoeff`` build diffrax's
    ``PIDController`` (or pass ``stepsize_controller`` yourself)::

        cfg = pj.SolverConfig(rtol=1e-6, atol=1e-8, solver="dopri5")
        cfg = pj.solver_config.TRAJECTORY.replace(rtol=1e-10)  # a copy, one setting changed

    Attributes:
        solver: an explicit Runge-Kutta diffrax solver (default ``Tsit5``).
        stepsize_controller: a ``diffrax.PIDController``: ``rtol``, ``atol`` (the error norm
            is the RMS of ``err / (atol + rtol |y|)`` over the 13 states of docs/model.md
            section 1, SI units), ``pcoeff``, ``icoeff`` (``0, 1`` is the I controller,
            ``0.4, 0.3`` a PI controller with fewer rejected steps).
        max_steps: the most steps (accepted and rejected) a solve may take; a solve that needs
            more ends with ``max_steps_reached``.
        dt0: first step, s; ``None`` lets diffrax choose (0.01 s here).
        adjoint: how reverse-mode gradients are taken: a diffrax adjoint (default
            ``RecursiveCheckpointAdjoint``) or :class:`paradyn_jax.StageJacobianAdjoint`.
    """

    solver: diffrax.AbstractSolver
    stepsize_controller: diffrax.PIDController
    max_steps: int = eqx.field(static=True)
    dt0: float | None = eqx.field(static=True)
    adjoint: Any

    def __init__(self, solver="tsit5", *, rtol: float = 1e-8, atol: float = 1e-10,
                 pcoeff: float = 0.0, icoeff: float = 1.0, max_steps: int = 200_000,
                 dt0: float | None = None, adjoint=None,
                 stepsize_controller: diffrax.PIDController | None = None):
        import diffrax

        self.solver = make_solver(solver)
        if stepsize_controller is None:
            n = _checked_numbers(dict(rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff))
            stepsize_controller = diffrax.PIDController(
                rtol=n["rtol"], atol=n["atol"], pcoeff=n["pcoeff"], icoeff=n["icoeff"])
        elif not isinstance(stepsize_controller, diffrax.PIDController):
            raise ParadynError("stepsize_controller: must be a diffrax.PIDController, got "
                               f"{type(stepsize_controller).__name__}")
        self.stepsize_controller = stepsize_controller
        n = _checked_numbers(dict(max_steps=max_steps, dt0=dt0))
        self.max_steps = n["max_steps"]
        self.dt0 = n["dt0"]
        self.adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint

    # -- the controller's settings, by name ----------------------------------------------
    @property
    def rtol(self) -> float:
        return self.stepsize_controller.rtol

    @property
    def atol(self) -> float:
        return self.stepsize_controller.atol

    @property
    def pcoeff(self) -> float:
        return self.stepsize_controller.pcoeff

    @property
    def icoeff(self) -> float:
        return self.stepsize_controller.icoeff

    @property
    def solver_name(self) -> str:
        return solver_name(self.solver)

    def settings(self) -> dict:
        """The settings by name (:data:`SETTINGS`), the solver by its name."""
        return dict(solver=self.solver_name, rtol=float(self.rtol), atol=float(self.atol),
                    pcoeff=float(self.pcoeff), icoeff=float(self.icoeff),
                    max_steps=self.max_steps, dt0=self.dt0, adjoint=self.adjoint)

    def replace(self, **changes) -> "SolverConfig":
        """A copy with the named settings (:data:`SETTINGS`) changed."""
        unknown = sorted(set(changes) - set(SETTINGS))
        if unknown:
            raise ParadynError(f"{unknown[0]}: not a solver setting (known: "
                               f"{', '.join(SETTINGS)})")
        kw = self.settings()
        kw["solver"] = self.solver
        kw.update(changes)
        return SolverConfig(**kw)

    # -- a record for files and worker processes ------------------------------------------
    def to_record(self) -> dict:
        """The settings as plain JSON values (what a sweep file records and a Dask task
        carries). The adjoint is not recorded: it does not change a forward solve."""
        rec = self.settings()
        del rec["adjoint"]
        if rec["solver"] not in SOLVER_NAMES:
            raise ParadynError(f"solver: {rec['solver']} cannot be recorded by name; use one "
                               f"of {', '.join(SOLVER_NAMES)}")
        return rec

    @classmethod
    def from_record(cls, record: Mapping) -> "SolverConfig":
        """The configuration of a :meth:`to_record` dictionary."""
        return cls(**{k: record[k] for k in SETTINGS if k in record and k != "adjoint"})

    def __repr__(self) -> str:
        s = self.settings()
        adj = type(self.adjoint).__name__
        return (f"SolverConfig(solver={s['solver']!r}, rtol={s['rtol']:g}, atol={s['atol']:g}, "
                f"pcoeff={s['pcoeff']:g}, icoeff={s['icoeff']:g}, max_steps={s['max_steps']}, "
                f"dt0={s['dt0']!r}, adjoint={adj})")


#: The names built on first use (``SHOOTING``'s configuration lives in
#: :mod:`paradyn_jax.stability.periodic`; its settings are here for the command lines).
_LAZY = ("SOLVERS", "TRAJECTORY", "SWEEP", "FIT", "REFERENCE")


def __getattr__(name: str):
    """:data:`SOLVERS` (name -> diffrax class) and the default configurations
    :data:`TRAJECTORY`, :data:`SWEEP`, :data:`FIT`, :data:`REFERENCE`, built on first use
    (so that importing this module does not import diffrax)."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = (_solver_classes() if name == "SOLVERS"
             else SolverConfig(**DEFAULT_SETTINGS[name]))
    globals()[name] = value
    return value


def resolve(config: SolverConfig | None, default: SolverConfig, where: str,
            **loose) -> SolverConfig:
    """The configuration a front end uses: ``config`` (or ``default``) with the loose
    keywords of the first release folded in.

    ``rtol`` and ``atol`` stay as shorthand where docs/interface.md names them; the other
    loose keywords (``solver``, ``max_steps``, ``dt0``, ``pcoeff``, ``icoeff``, ``adjoint``)
    still work for this release and warn.
    """
    import warnings

    if config is not None and not isinstance(config, SolverConfig):
        raise ParadynError(f"{where}: config must be a paradyn_jax.SolverConfig, got "
                           f"{type(config).__name__}")
    base = default if config is None else config
    given = {k: v for k, v in loose.items() if v is not None}
    if not given:
        return base
    deprecated = sorted(set(given) - {"rtol", "atol"})
    if deprecated:
        warnings.warn(f"{where}: the keywords {', '.join(deprecated)} are deprecated; pass "
                      f"config=paradyn_jax.SolverConfig({', '.join(f'{k}=...' for k in deprecated)})"
                      " instead", DeprecationWarning, stacklevel=3)
    return base.replace(**given)


__all__ = ["SolverConfig", "SOLVERS", "SOLVER_NAMES", "SETTINGS", "DEFAULT_SETTINGS",  # noqa: F822
           "TRAJECTORY", "SWEEP", "FIT", "REFERENCE", "make_solver", "solver_name",
           "check_record", "resolve"]
