"""paradyn-jax: a differentiable six-degree-of-freedom parachute simulator with the full
Kirchhoff added-mass tensor (J. A. Eaton, "Added Mass and the Dynamic Stability of
Parachutes", AIAA 82-4113). The model is ``docs/model.md``.

float64 is the caller's choice: ``jax.config.update("jax_enable_x64", True)``.

Every core by default: importing paradyn_jax before JAX's backend starts asks JAX for one
CPU device per core, so that sweeps run on all of them (:mod:`paradyn_jax.devices`;
``PARADYN_CPU_DEVICES=0`` opts out).
"""

from . import devices as devices

devices.use_all_cores()

from .adjoint import StageJacobianAdjoint as StageJacobianAdjoint
from .aero import descent_speed as descent_speed
from .assessment import CLASSES as CLASSES
from .assessment import assess as assess
from .cache import enable_compilation_cache as enable_compilation_cache
from .config import load_system as load_system
from .config import personnel as personnel
from .config import to_config as to_config
from .eom import vector_field as vector_field
from .errors import ConfigError as ConfigError
from .errors import ParadynError as ParadynError
from .errors import SolveError as SolveError
from .solver_config import SolverConfig as SolverConfig
from .simulate import Solution as Solution
from .release import initial_state as initial_state
from .simulate import simulate as simulate
from .batch import sweep as sweep
from .system import System as System
from .system import replace as replace
from .system import value as value
from .stability import trim as trim
from .stability import linearize as linearize
from .stability import modes as modes
from .stability import pendulum_mode as pendulum_mode
from .stability import sensitivities as sensitivities
from .stability import large_disturbance_sensitivities as large_disturbance_sensitivities
from .stability import equilibria as equilibria
from .stability import hopf_points as hopf_points
from .stability import periodic_orbit as periodic_orbit

__all__ = ["sweep", "assess", "CLASSES", "System", "load_system", "personnel", "to_config",
           "replace", "value", "vector_field", "initial_state", "simulate", "Solution",
           "SolverConfig", "StageJacobianAdjoint", "enable_compilation_cache", "ParadynError", "ConfigError", "SolveError",
           "descent_speed",
           "trim", "linearize", "modes", "pendulum_mode", "sensitivities",
           "large_disturbance_sensitivities"]
__all__ += ["equilibria", "hopf_points", "periodic_orbit"]
def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("paradyn-jax")   # the one place: pyproject.toml
    except metadata.PackageNotFoundError:        # pragma: no cover - a source tree
        return "0+unknown"


__version__ = _version()
