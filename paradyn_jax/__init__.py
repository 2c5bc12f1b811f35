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

# The public names are imported on first use (PEP 562), so that ``import paradyn_jax`` costs
# JAX and little else: a command line that reads a stored program back never imports diffrax.
_HOMES = {
    "StageJacobianAdjoint": "adjoint",
    "descent_speed": "aero",
    "CLASSES": "assessment", "assess": "assessment",
    "enable_compilation_cache": "cache",
    "load_system": "config", "personnel": "config", "to_config": "config",
    "vector_field": "eom",
    "ConfigError": "errors", "ParadynError": "errors", "SolveError": "errors",
    "SolverConfig": "solver_config",
    "Solution": "simulate", "simulate": "simulate",
    "initial_state": "release",
    "sweep": "batch",
    "System": "system", "replace": "config", "value": "system",
    "trim": "stability", "linearize": "stability", "modes": "stability",
    "pendulum_mode": "stability", "sensitivities": "stability",
    "large_disturbance_sensitivities": "stability", "equilibria": "stability",
    "hopf_points": "stability", "periodic_orbit": "stability",
}

__all__ = ["sweep", "assess", "CLASSES", "System", "load_system", "personnel", "to_config",
           "replace", "value", "vector_field", "initial_state", "simulate", "Solution",
           "SolverConfig", "StageJacobianAdjoint", "enable_compilation_cache", "ParadynError",
           "ConfigError", "SolveError", "descent_speed", "trim", "linearize", "modes",
           "pendulum_mode", "sensitivities", "large_disturbance_sensitivities", "equilibria",
           "hopf_points", "periodic_orbit"]


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("paradyn-jax")   # the one place: pyproject.toml
    except metadata.PackageNotFoundError:        # pragma: no cover - a source tree
        return "0+unknown"


def __getattr__(name: str):
    """A public name (:data:`__all__`), ``__version__`` or a submodule, imported on first
    use."""
    import importlib

    if name == "__version__":
        value = _version()
    elif name in _HOMES:
        value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
    else:
        try:
            value = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__) | {"__version__"})


class _Package(type(devices)):
    """The package's module type: the function ``simulate`` keeps its name when its module,
    ``paradyn_jax.simulate``, is imported (the import system would set the package's
    attribute to the module)."""

    def __setattr__(self, name, value):
        if name == "simulate" and value is _sys.modules.get(f"{__name__}.simulate"):
            value = value.simulate
        super().__setattr__(name, value)


import sys as _sys  # noqa: E402

_sys.modules[__name__].__class__ = _Package
