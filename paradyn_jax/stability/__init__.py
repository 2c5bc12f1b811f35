"""Linear stability: trim, small-disturbance modes and exact sensitivities (the linear half of
the paper's stability study; docs/model.md sections 4-7).

Everything here is built on :func:`paradyn_jax.vector_field`, so it holds for every
formulation (``kirchhoff``, Eqs. 9-10; ``tory_ayres``, Eqs. 11-12; ``none``). One module per
step of the study:

- :mod:`.equilibrium`: the planar steady state (:func:`trim`; vertical descent, or the steady
  glide of a canopy unstable at ``alpha = 0``), differentiable by the implicit function
  theorem;
- :mod:`.linearisation`: the exact nine-state Jacobian about it (:func:`linearize`) and its
  longitudinal and lateral blocks;
- :mod:`.modal`: eigenvalues with their derivative, the pendulum mode
  (:func:`pendulum_mode`) and the table of every mode (:func:`modes`);
- :mod:`.sensitivity`: exact derivatives of the pendulum mode (:func:`sensitivities`) and of
  the large-disturbance metrics (:func:`large_disturbance_sensitivities`);
- :mod:`.equilibria`: every steady descent with all its modes (:func:`equilibria`);
- :mod:`.continuation`: pseudo-arclength branches of steady descents in any value, their
  eigenvalues and folds (:func:`continue_equilibria`);
- :mod:`.hopf`: Hopf points by Newton on ``Re lambda = 0`` (:func:`hopf_points`) and their
  exact derivatives (:func:`hopf_gradient`);
- :mod:`.periodic`: limit cycles by shooting with their Floquet multipliers
  (:func:`periodic_orbit`), cycle branches and their folds (:func:`continue_cycles`);
- :mod:`.cycle_folds`: folds of cycles located exactly (:func:`locate_cycle_fold`), their
  derivatives by the implicit function theorem (:func:`fold_sensitivity`) and the curve of
  them in two values (:func:`trace_fold_of_cycles`);
- :mod:`.boundaries`: Hopf curves and the fold-of-cycles curve in two values
  (:func:`hopf_curves`, :func:`fold_of_cycles_curve`) over the trim's linear stability
  (:func:`trim_stability_grid`).

The method is docs/stability-maps.md.

The ``paradyn stability`` report (JSON) is built by :mod:`paradyn_jax.cli.stability`.
"""

from ..system import value as parameter_value  # the name of the first release
from .equilibrium import Trim as Trim
from .equilibrium import alpha_guess_array as alpha_guess_array
from .equilibrium import cn_zero_deg as cn_zero_deg
from .equilibrium import default_alpha_guess_deg as default_alpha_guess_deg
from .equilibrium import planar_state as planar_state
from .equilibrium import trim as trim
from .equilibrium import trim_residual as trim_residual
from .linearisation import LATERAL as LATERAL
from .linearisation import LONGITUDINAL as LONGITUDINAL
from .linearisation import STATE_NAMES as STATE_NAMES
from .linearisation import STATE_UNITS as STATE_UNITS
from .linearisation import blocks as blocks
from .linearisation import linearize as linearize
from .linearisation import reduced_vector_field as reduced_vector_field
from .modal import PendulumMode as PendulumMode
from .modal import eig as eig
from .modal import eigvals as eigvals
from .modal import modes as modes
from .modal import pendulum_mode as pendulum_mode
from .continuation import continue_equilibria as continue_equilibria
from .continuation import locate_fold as locate_fold
from .equilibria import equilibria as equilibria
from .hopf import hopf_gradient as hopf_gradient
from .hopf import hopf_points as hopf_points
from .periodic import PeriodicOrbit as PeriodicOrbit
from .periodic import continue_cycles as continue_cycles
from .periodic import cycle_from_hopf as cycle_from_hopf
from .periodic import periodic_orbit as periodic_orbit
from .periodic import shoot as shoot
from .periodic import arc_starts as arc_starts
from .periodic import shooting_condition as shooting_condition
from .boundaries import fold_of_cycles_curve as fold_of_cycles_curve
from .cycle_folds import fold_sensitivities as fold_sensitivities
from .cycle_folds import fold_sensitivity as fold_sensitivity
from .cycle_folds import locate_cycle_fold as locate_cycle_fold
from .cycle_folds import trace_fold_of_cycles as trace_fold_of_cycles
from .boundaries import hopf_curves as hopf_curves
from .boundaries import trace_hopf_curve as trace_hopf_curve
from .boundaries import trim_stability_grid as trim_stability_grid
from .sensitivity import SENSITIVITY_PARAMETERS as SENSITIVITY_PARAMETERS
from .sensitivity import default_parameters as default_parameters
from .sensitivity import finite_difference_sensitivities as finite_difference_sensitivities
from .sensitivity import large_disturbance_sensitivities as large_disturbance_sensitivities
from .sensitivity import parameter_names as parameter_names
from .sensitivity import sensitivities as sensitivities
from .sensitivity import sensitivities_with_mode as sensitivities_with_mode

__all__ = [
    # equilibrium
    "Trim", "trim", "trim_residual", "planar_state", "default_alpha_guess_deg",
    "alpha_guess_array", "cn_zero_deg",
    # linearisation
    "STATE_NAMES", "STATE_UNITS", "LONGITUDINAL", "LATERAL", "linearize",
    "reduced_vector_field", "blocks",
    # modal
    "eig", "eigvals", "PendulumMode", "pendulum_mode", "modes",
    # sensitivity
    "SENSITIVITY_PARAMETERS", "default_parameters", "parameter_names", "parameter_value",
    "sensitivities", "sensitivities_with_mode", "finite_difference_sensitivities",
    "large_disturbance_sensitivities",
    # equilibria, continuation, Hopf points
    "equilibria", "continue_equilibria", "locate_fold", "hopf_points", "hopf_gradient",
    # periodic orbits and two-parameter boundaries
    "PeriodicOrbit", "periodic_orbit", "shoot", "arc_starts", "shooting_condition",
    "continue_cycles", "cycle_from_hopf", "hopf_curves",
    "trace_hopf_curve", "fold_of_cycles_curve", "trim_stability_grid",
    # folds of cycles
    "locate_cycle_fold", "fold_sensitivity", "fold_sensitivities", "trace_fold_of_cycles",
]
