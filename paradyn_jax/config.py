"""Reading and validating a system configuration (docs/model.md section 8).

Validation happens here, once, in plain Python: a jitted function never checks a
configuration. Every refusal is a :class:`paradyn_jax.errors.ConfigError` (a ``ValueError``)
whose message starts with the key path of the offending value, e.g.
``added_mass.mu33: must be a finite number, got "0.4x"``.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Mapping

import jax.numpy as jnp
import numpy as np

from .added_mass import added_mass_components
from .errors import ConfigError
from .mass import definiteness_margins
from .presets import AERO_PRESETS, PRESET_ALPHA_DEG, personnel_config
from .system import FORMULATIONS, System

_BODY_KEYS = {"name": True, "mass": True, "z": True, "Ixx": True, "Izz": True}
_CANOPY_KEYS = {"D0": True, "aero": True, "Cmq": False, "z_cp": False}
_ADDED_MASS_KEYS = {"mu11": True, "mu33": True, "mu55": False, "mu15": False, "mu66": False}
_ENV_KEYS = {"rho": False, "g": False, "wind_ned": False}
_TOP_KEYS = {"name": False, "bodies": True, "canopy": True, "added_mass": True,
             "formulation": False, "environment": False}
DEFAULTS = {"canopy.Cmq": 0.0, "canopy.z_cp": 0.0, "added_mass.mu55": 0.01,
            "added_mass.mu15": 0.0, "added_mass.mu66": 0.0, "environment.rho": 1.225,
            "environment.g": 9.80665, "environment.wind_ned": [0.0, 0.0, 0.0]}


def _show(value: Any) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _fail(path: str, what: str, value: Any = ...) -> None:
    got = "" if value is ... else f", got {_show(value)}"
    raise ConfigError(f"{path}: {what}{got}")


def _check_keys(obj: Any, spec: Mapping[str, bool], path: str) -> None:
    if not isinstance(obj, Mapping):
        _fail(path or "<config>", "must be a JSON object", obj)
    prefix = f"{path}." if path else ""
    for key in obj:
        if key not in spec:
            _fail(f"{prefix}{key}", f"unknown key (known: {', '.join(spec)})")
    for key, required in spec.items():
        if required and key not in obj:
            _fail(f"{prefix}{key}", "missing required key")


def _number(value: Any, path: str, *, minimum: float | None = None,
            strictly: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, "must be a finite number", value)
    if not math.isfinite(value):
        _fail(path, "must be a finite number", value)
    if minimum is not None:
        if strictly and not value > minimum:
            _fail(path, f"must be > {minimum:g}", value)
        if not strictly and not value >= minimum:
            _fail(path, f"must be >= {minimum:g}", value)
    return float(value)


def _numbers(value: Any, path: str, length: int | None = None) -> list[float]:
    if not isinstance(value, (list, tuple)):
        _fail(path, "must be a list of numbers", value)
    if length is not None and len(value) != length:
        _fail(path, f"must have {length} entries, has {len(value)}")
    return [_number(v, f"{path}[{i}]") for i, v in enumerate(value)]


def _aero_table(aero: Any, path: str) -> tuple[str | None, list, list, list]:
    if isinstance(aero, str):
        if aero not in AERO_PRESETS:
            _fail(path, f"unknown preset (known: {', '.join(AERO_PRESETS)})", aero)
        table = AERO_PRESETS[aero]
        return str(aero), list(PRESET_ALPHA_DEG), list(table["CT"]), list(table["CN"])
    _check_keys(aero, {"alpha_deg": True, "CT": True, "CN": True}, path)
    alpha = _numbers(aero["alpha_deg"], f"{path}.alpha_deg")
    n = len(alpha)
    if n < 3:
        _fail(f"{path}.alpha_deg", f"needs at least 3 points, has {n}")
    CT = _numbers(aero["CT"], f"{path}.CT", n)
    CN = _numbers(aero["CN"], f"{path}.CN", n)
    for i in range(1, n):
        if not alpha[i] > alpha[i - 1]:
            _fail(f"{path}.alpha_deg[{i}]", f"must be strictly increasing "
                  f"(follows {alpha[i - 1]:g})", alpha[i])
    if alpha[0] != 0.0 or alpha[-1] != 180.0:
        _fail(f"{path}.alpha_deg", "must cover [0, 180] exactly: first 0, last 180",
              [alpha[0], alpha[-1]])
    # Axisymmetry: no normal force when the flow is along the axis; the force law divides
    # C_N by sin(alpha), so these zeros are what keeps it finite.
    if CN[0] != 0.0 or CN[-1] != 0.0:
        _fail(f"{path}.CN", "must be 0 at alpha 0 and 180 (axisymmetric canopy)",
              [CN[0], CN[-1]])
    return None, alpha, CT, CN


def validate_config(config: Any) -> dict:
    """Check a configuration dictionary; return it with defaults filled in (a new dict)."""
    _check_keys(config, _TOP_KEYS, "")
    out: dict = {"name": config.get("name", "")}
    if not isinstance(out["name"], str):
        _fail("name", "must be a string", out["name"])
    out["name"] = str(out["name"])

    bodies = config["bodies"]
    if not isinstance(bodies, list) or not bodies:
        _fail("bodies", "must be a non-empty list of bodies", bodies)
    out["bodies"] = []
    names = []
    for i, body in enumerate(bodies):
        path = f"bodies[{i}]"
        _check_keys(body, _BODY_KEYS, path)
        name = body["name"]
        if not isinstance(name, str) or not name:
            _fail(f"{path}.name", "must be a non-empty string", name)
        if name in names:
            _fail(f"{path}.name", "duplicate body name", name)
        names.append(name)
        out["bodies"].append({
            "name": str(name),
            "mass": _number(body["mass"], f"{path}.mass", minimum=0.0),
            "z": _number(body["z"], f"{path}.z"),
            "Ixx": _number(body["Ixx"], f"{path}.Ixx", minimum=0.0),
            "Izz": _number(body["Izz"], f"{path}.Izz", minimum=0.0),
        })
    if names.count("store") != 1:
        _fail("bodies", "exactly one body must be named \"store\"", names)
    if sum(b["mass"] for b in out["bodies"]) <= 0.0:
        _fail("bodies", "total mass must be > 0")

    canopy = config["canopy"]
    _check_keys(canopy, _CANOPY_KEYS, "canopy")
    aero_name, alpha, CT, CN = _aero_table(canopy["aero"], "canopy.aero")
    out["canopy"] = {
        "D0": _number(canopy["D0"], "canopy.D0", minimum=0.0, strictly=True),
        "aero": aero_name if aero_name is not None
        else {"alpha_deg": alpha, "CT": CT, "CN": CN},
        "Cmq": _number(canopy.get("Cmq", DEFAULTS["canopy.Cmq"]), "canopy.Cmq"),
        "z_cp": _number(canopy.get("z_cp", DEFAULTS["canopy.z_cp"]), "canopy.z_cp"),
    }

    am = config["added_mass"]
    _check_keys(am, _ADDED_MASS_KEYS, "added_mass")
    out["added_mass"] = {}
    for key in _ADDED_MASS_KEYS:
        value = am.get(key, DEFAULTS.get(f"added_mass.{key}"))
        # Ideal-fluid added mass is positive semi-definite: its diagonal cannot be negative.
        minimum = None if key == "mu15" else 0.0
        out["added_mass"][key] = _number(value, f"added_mass.{key}", minimum=minimum)

    formulation = config.get("formulation", "kirchhoff")
    if formulation not in FORMULATIONS:
        _fail("formulation", f"must be one of {', '.join(FORMULATIONS)}", formulation)
    out["formulation"] = str(formulation)
    if formulation == "tory_ayres" and out["added_mass"]["mu15"] != 0.0:
        _fail("added_mass.mu15", "must be 0 with formulation \"tory_ayres\" "
              "(Eqs. 11-12 have no A15)", out["added_mass"]["mu15"])

    env = config.get("environment", {})
    _check_keys(env, _ENV_KEYS, "environment")
    out["environment"] = {
        "rho": _number(env.get("rho", DEFAULTS["environment.rho"]), "environment.rho",
                       minimum=0.0),
        "g": _number(env.get("g", DEFAULTS["environment.g"]), "environment.g"),
        "wind_ned": _numbers(env.get("wind_ned", DEFAULTS["environment.wind_ned"]),
                             "environment.wind_ned", 3),
    }
    _check_mass_matrix(out)
    return out


def _check_mass_matrix(config: dict) -> None:
    """``M_B + A`` must be positive definite (:func:`paradyn_jax.mass.definiteness_margins`)."""
    bodies = config["bodies"]
    m = sum(b["mass"] for b in bodies)
    K1 = sum(b["mass"] * b["z"] for b in bodies)
    Ixx = sum(b["Ixx"] + b["mass"] * b["z"] ** 2 for b in bodies)
    Izz = sum(b["Izz"] for b in bodies)
    z_s = next(b["z"] for b in bodies if b["name"] == "store")
    am = config["added_mass"]
    A = added_mass_components(am["mu11"], am["mu33"], am["mu55"], am["mu15"], am["mu66"], m,
                              z_s, Izz, config["formulation"])
    margins = definiteness_margins(m, K1, Ixx, Izz, *A)
    problems = [f"{name} = {v:.6g}" for name, v in margins.items() if not v > 0]
    if problems:
        raise ConfigError("added_mass: M_B + A is not positive definite: "
                          + "; ".join(problems) + " (must be > 0)")


def system_from_config(config: dict, dtype=None) -> System:
    """Build a :class:`System` from an already validated configuration."""
    def arr(x):
        return jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dtype)

    bodies = config["bodies"]
    aero = config["canopy"]["aero"]
    if isinstance(aero, str):
        table = {"alpha_deg": PRESET_ALPHA_DEG, **AERO_PRESETS[aero]}
    else:
        table = aero
    am, env, canopy = config["added_mass"], config["environment"], config["canopy"]
    names = tuple(b["name"] for b in bodies)
    return System(
        body_mass=arr([b["mass"] for b in bodies]),
        body_z=arr([b["z"] for b in bodies]),
        body_Ixx=arr([b["Ixx"] for b in bodies]),
        body_Izz=arr([b["Izz"] for b in bodies]),
        D0=arr(canopy["D0"]), Cmq=arr(canopy["Cmq"]), z_cp=arr(canopy["z_cp"]),
        aero_alpha_deg=arr(table["alpha_deg"]), aero_CT=arr(table["CT"]),
        aero_CN=arr(table["CN"]),
        mu11=arr(am["mu11"]), mu33=arr(am["mu33"]), mu55=arr(am["mu55"]),
        mu15=arr(am["mu15"]), mu66=arr(am["mu66"]),
        rho=arr(env["rho"]), g=arr(env["g"]), wind_ned=arr(env["wind_ned"]),
        formulation=config["formulation"], body_names=names,
        store_index=names.index("store"),
    )


def load_system(source: str | os.PathLike | Mapping, *, dtype=None) -> System:
    """Read, validate and build a system (docs/model.md section 8).

    Args:
        source: a path to a JSON file, or the configuration as a dictionary.
        dtype: floating dtype of the leaves; default: JAX's default float (float64 only when
            the caller enabled ``jax_enable_x64``).

    Raises:
        ValueError: with a one-line message naming the file (if any) and the key path.
    """
    if isinstance(source, Mapping):
        return system_from_config(validate_config(source), dtype)
    path = os.fspath(source)
    try:
        with open(path, encoding="utf-8") as f:
            config = json.load(f)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read configuration: {e.strerror or e}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid JSON: {e}") from None
    try:
        return system_from_config(validate_config(config), dtype)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def personnel(canopy: str = "flat_circular", *, dtype=None, **overrides) -> System:
    """The reference 28 ft personnel parachute with a 100 kg store (docs/model.md section 7).

    Args:
        canopy: ``"flat_circular"`` or ``"aeroconical"``.
        **overrides: flat names (``mu11``, ``mu33``, ``mu55``, ``mu15``, ``mu66``, ``D0``,
            ``Cmq``, ``z_cp``, ``rho``, ``g``, ``wind_ned``, ``formulation``, ``name``).
    """
    return load_system(personnel_config(canopy, **overrides), dtype=dtype)


def preset_name(system: System) -> str | None:
    """The name of the aerodynamic preset whose table ``system`` holds, or None."""
    alpha = np.asarray(system.aero_alpha_deg, np.float64)
    for name, table in AERO_PRESETS.items():
        if (alpha.shape == (len(PRESET_ALPHA_DEG),)
                and np.array_equal(alpha, np.asarray(PRESET_ALPHA_DEG, np.float64))
                and np.array_equal(np.asarray(system.aero_CT, np.float64),
                                   np.asarray(table["CT"], np.float64))
                and np.array_equal(np.asarray(system.aero_CN, np.float64),
                                   np.asarray(table["CN"], np.float64))):
            return name
    return None


def to_config(system: System, name: str = "") -> dict:
    """The configuration dictionary of ``system`` (plain floats; round-trips through
    :func:`load_system`). A table equal to a preset's is written by the preset's name;
    ``name`` is the configuration's free-text name."""
    def f(x):
        return float(np.asarray(x))

    bodies = [{"name": n, "mass": f(system.body_mass[i]), "z": f(system.body_z[i]),
               "Ixx": f(system.body_Ixx[i]), "Izz": f(system.body_Izz[i])}
              for i, n in enumerate(system.body_names)]
    aero: Any = preset_name(system)
    if aero is None:
        aero = {"alpha_deg": np.asarray(system.aero_alpha_deg, float).tolist(),
                "CT": np.asarray(system.aero_CT, float).tolist(),
                "CN": np.asarray(system.aero_CN, float).tolist()}
    return {
        "name": str(name),
        "bodies": bodies,
        "canopy": {"D0": f(system.D0), "aero": aero, "Cmq": f(system.Cmq),
                   "z_cp": f(system.z_cp)},
        "added_mass": {k: f(getattr(system, k)) for k in _ADDED_MASS_KEYS},
        "formulation": system.formulation,
        "environment": {"rho": f(system.rho), "g": f(system.g),
                        "wind_ned": np.asarray(system.wind_ned, float).tolist()},
    }
