"""Reading and validating a system configuration (docs/model.md section 8).

Validation happens here, once per load, on the host: a jitted function never checks a
configuration. Every refusal is a :class:`paradyn_jax.errors.ConfigError` (a ``ValueError``)
whose one-line message starts with the key path of the offending value (after the file
name, when loading from a file), e.g. ``added_mass.mu33: must be a finite number, got "0.4x"``.

What a configuration :func:`load_system` accepts guarantees:

1. every value has its JSON type and is finite; masses, inertias and added-mass diagonal
   ratios are >= 0, the total mass, ``D0`` and ``rho`` are > 0, ``g`` is >= 0, a user table
   has ``C_T(0) > 0`` (steady descent needs drag) and ``C_N = 0`` at 0 and 180 deg;
2. ``M_B + A`` is positive definite (:func:`paradyn_jax.mass.definiteness_margins`);
3. the quantities the vector field is built from are finite in the system's dtype: ``m``,
   ``K1``, ``Ixx``, ``Izz``, ``z_G``, the added-mass components, ``(M_B + A)^-1``, ``S0 > 0``,
   the weight ``m g``, the steady descent speed ``V_e``, the force scale ``rho S0 V_e^2 / 2``
   times the largest table coefficient, its moment arm ``z_cp``, the pitch-damping
   coefficient, the momenta at ``V_e``. A refusal names the keys the quantity grows from
   (:class:`_Blamed`);
4. last, the descent speed, the release state ``initial_state(system, 30.0)``, the vector
   field there and the interpolant's coefficients, evaluated once on the host, are finite.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from typing import Any, Iterable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .added_mass import added_mass_components
from .errors import ConfigError, known_now, one_line
from .mass import definiteness_margins
from .presets import AERO_PRESETS, PRESET_ALPHA_DEG, personnel_config
from .system import FORMULATIONS, System
from .system import replace as _unchecked_replace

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
    """``value`` as JSON (else its repr), cut to 60 characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        try:
            text = repr(value)
        except (ValueError, RecursionError):  # e.g. an int of more than 4300 digits
            text = f"<{type(value).__name__}>"
    return text if len(text) <= 60 else text[:57] + "..."


def _fail(path: str, what: str, value: Any = ...) -> None:
    got = "" if value is ... else f", got {_show(value)}"
    raise ConfigError(one_line(f"{path}: {what}{got}"))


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
    """``value`` as a float: a real number (not a bool), finite, and at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        _fail(path, "must be a finite number", value)
    try:
        x = float(value)
    except (OverflowError, TypeError, ValueError):  # an integer beyond float range
        x = math.inf
    if not math.isfinite(x):
        _fail(path, "must be a finite number", value)
    if minimum is not None:
        if strictly and not x > minimum:
            _fail(path, f"must be > {minimum:g}", value)
        if not strictly and not x >= minimum:
            _fail(path, f"must be >= {minimum:g}", value)
    return x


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
    if not isinstance(aero, Mapping):
        _fail(path, f"must be a preset name ({', '.join(AERO_PRESETS)}) or a table "
              "{\"alpha_deg\": [...], \"CT\": [...], \"CN\": [...]}", aero)
    _check_keys(aero, {"alpha_deg": True, "CT": True, "CN": True}, path)
    alpha = _numbers(aero["alpha_deg"], f"{path}.alpha_deg")
    n = len(alpha)
    if n < 3:
        _fail(f"{path}.alpha_deg", f"needs at least 3 points, has {n}")
    CT, CN = (_numbers(aero[c], f"{path}.{c}") for c in ("CT", "CN"))
    for c, values in (("CT", CT), ("CN", CN)):
        if len(values) != n:
            _fail(f"{path}.alpha_deg, {path}.{c}", f"must have as many entries, "
                  f"have {n} and {len(values)}")
    # The grid covers [0, 180] exactly: first 0, last 180, strictly increasing between.
    for i, end in ((0, 0.0), (n - 1, 180.0)):
        if alpha[i] != end:
            _fail(f"{path}.alpha_deg[{i}]", f"must be {end:g} (the table covers [0, 180] "
                  "exactly)", alpha[i])
    for i, a in enumerate(alpha):
        if not 0.0 <= a <= 180.0:
            _fail(f"{path}.alpha_deg[{i}]", "must be in [0, 180]", a)
    for i in range(1, n):
        if not alpha[i] > alpha[i - 1]:
            _fail(f"{path}.alpha_deg[{i - 1}], {path}.alpha_deg[{i}]",
                  "must be strictly increasing", [alpha[i - 1], alpha[i]])
    # Axisymmetry: no normal force when the flow is along the axis; the force law divides
    # C_N by sin(alpha), so these zeros are what keeps it finite.
    for i in (0, n - 1):
        if CN[i] != 0.0:
            _fail(f"{path}.CN[{i}]", f"must be 0 (at alpha {alpha[i]:g} deg: axisymmetric "
                  "canopy)", CN[i])
    # The steady descent speed sqrt(2 m g / (rho S0 C_T(0))) needs drag at alpha = 0.
    if not CT[0] > 0.0:
        _fail(f"{path}.CT[0]", "must be > 0 (the steady descent speed "
              "sqrt(2 m g / (rho S0 C_T(0))) needs drag at alpha 0)", CT[0])
    return None, alpha, CT, CN


def validate_config(config: Any, *, dtype=None) -> dict:
    """Check a configuration dictionary; return it with defaults filled in (a new dict).

    Rules 1-3 of this module's docstring; ``dtype`` is the floating dtype the derived
    quantities must be finite in (default float64). Raises :class:`ConfigError`."""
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
        # rho = 0 has no steady descent (V_e infinite); g = 0 is a fall without weight.
        "rho": _number(env.get("rho", DEFAULTS["environment.rho"]), "environment.rho",
                       minimum=0.0, strictly=True),
        "g": _number(env.get("g", DEFAULTS["environment.g"]), "environment.g", minimum=0.0),
        "wind_ned": _numbers(env.get("wind_ned", DEFAULTS["environment.wind_ned"]),
                             "environment.wind_ned", 3),
    }
    _check_derived(out, np.float64 if dtype is None else dtype)
    return out


class _Blamed:
    """A number derived from the configuration, with the key paths it grows from (for the
    refusal's message): a product, quotient or power grows from all its operands, a sum from
    its dominant term (from both when neither is twice the other, or both are non-finite).

    Arithmetic is in the system's dtype with subnormal operands and results flushed to zero,
    as XLA computes on CPU, so that what is finite here is finite in the vector field."""

    __slots__ = ("value", "keys")

    def __init__(self, value, keys: Iterable[str] = ()):
        tiny = np.finfo(value.dtype).tiny
        self.value = value * 0 if abs(value) < tiny else value
        self.keys = frozenset(keys)

    def _lift(self, other) -> "_Blamed":
        return other if isinstance(other, _Blamed) else _Blamed(self.value.dtype.type(other))

    def _operate(self, other, value, sum_like: bool) -> "_Blamed":
        other = self._lift(other)
        if not sum_like:
            return _Blamed(value, self.keys | other.keys)
        a, b = abs(self.value), abs(other.value)
        if np.isfinite(a) and np.isfinite(b) and (a >= 2 * b or b >= 2 * a):
            keys = self.keys if a > b else other.keys
        elif np.isfinite(a) != np.isfinite(b):
            keys = other.keys if np.isfinite(a) else self.keys
        else:
            keys = self.keys | other.keys
        return _Blamed(value, keys)

    def __add__(self, other):
        return self._operate(other, self.value + self._lift(other).value, True)

    def __sub__(self, other):
        return self._operate(other, self.value - self._lift(other).value, True)

    def __mul__(self, other):
        return self._operate(other, self.value * self._lift(other).value, False)

    def __truediv__(self, other):
        return self._operate(other, self.value / self._lift(other).value, False)

    def __rtruediv__(self, other):
        return self._lift(other) / self

    def __pow__(self, n: int):
        return _Blamed(self.value ** n, self.keys)

    def __abs__(self):
        return _Blamed(abs(self.value), self.keys)

    def __neg__(self):
        return _Blamed(-self.value, self.keys)

    __radd__, __rmul__ = __add__, __mul__

    def __rsub__(self, other):
        return self._lift(other) - self

    def sqrt(self) -> "_Blamed":
        return _Blamed(np.sqrt(self.value), self.keys)


def _blamed_sum(terms: Iterable[_Blamed]) -> _Blamed:
    terms = list(terms)
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    return total


def _check_derived(config: dict, dtype) -> None:
    """Rules 2-3 of this module's docstring: ``M_B + A`` positive definite, and the
    quantities the vector field is built from finite in ``dtype``, in the order they are
    built; a refusal starts with the keys the quantity grows from."""
    dtype = np.dtype(dtype)
    order: dict[str, int] = {}

    def leaf(path: str, x: float) -> _Blamed:
        order[path] = len(order)
        v = dtype.type(x)
        if not np.isfinite(v):
            _fail(path, f"is beyond the range of {dtype.name} (the system's dtype)", x)
        return _Blamed(v, (path,))

    def head(q: _Blamed) -> str:
        return ", ".join(sorted(q.keys, key=lambda k: order.get(k, len(order)))) or "<config>"

    def finite(q: _Blamed, what: str) -> _Blamed:
        if not np.isfinite(q.value):
            raise ConfigError(f"{head(q)}: {what} is not finite ({q.value:g} in {dtype.name})")
        return q

    def positive(q: _Blamed, what: str, why: str) -> _Blamed:
        if not q.value > 0:
            raise ConfigError(f"{head(q)}: {what} = {q.value:.6g} {why}")
        return q

    with np.errstate(all="ignore"):
        bodies = [{k: leaf(f"bodies[{i}].{k}", b[k]) for k in ("mass", "z", "Ixx", "Izz")}
                  for i, b in enumerate(config["bodies"])]
        canopy, am, env = config["canopy"], config["added_mass"], config["environment"]
        aero = canopy["aero"]
        if isinstance(aero, str):
            preset = AERO_PRESETS[aero]
            CT0 = leaf("canopy.aero", preset["CT"][0])
            coefficient = leaf("canopy.aero", max(abs(c) for c in preset["CT"] + preset["CN"]))
        else:
            table = {f"canopy.aero.{c}[{i}]": v for c in ("CT", "CN")
                     for i, v in enumerate(aero[c])}
            table = {k: leaf(k, v) for k, v in table.items()}
            CT0 = table["canopy.aero.CT[0]"]
            coefficient = abs(max(table.values(), key=lambda q: abs(q.value)))
        D0, Cmq, z_cp = (leaf(f"canopy.{k}", canopy[k]) for k in ("D0", "Cmq", "z_cp"))
        mu = [leaf(f"added_mass.{k}", am[k]) for k in _ADDED_MASS_KEYS]
        rho, g = leaf("environment.rho", env["rho"]), leaf("environment.g", env["g"])
        for i, w in enumerate(env["wind_ned"]):
            leaf(f"environment.wind_ned[{i}]", w)

        # Mass properties (docs/model.md section 2), as System computes them.
        m = finite(_blamed_sum(b["mass"] for b in bodies), "the total mass m")
        positive(m, "the total mass m", "must be > 0")
        K1 = finite(_blamed_sum(b["mass"] * b["z"] for b in bodies),
                    "the first mass moment K1 = sum m_i z_i")
        Ixx = finite(_blamed_sum(b["Ixx"] + b["mass"] * b["z"] ** 2 for b in bodies),
                     "the lateral inertia about O, Ixx = sum (Ixx_i + m_i z_i^2),")
        Izz = finite(_blamed_sum(b["Izz"] for b in bodies), "the axial inertia Izz")
        finite(K1 / m, "the mass centre z_G = K1 / m")
        z_s = next(b["z"] for b, c in zip(bodies, config["bodies"]) if c["name"] == "store")

        # Added mass (section 3) and the positive-definite rule of M_B + A.
        A = added_mass_components(*mu, m, z_s, Izz, config["formulation"])
        for name, q in zip(("A11 = mu11 m", "A33 = mu33 m", "A55 = mu55 m z_s^2",
                            "A15 = mu15 m z_s", "A66 = mu66 Izz"), A):
            finite(q, f"the added mass {name}")
        A11, A33, A55, A15, A66 = A
        margins = definiteness_margins(m, K1, Ixx, Izz, *A)
        for name, q in margins.items():
            finite(q, f"{name} of M_B + A")
        for name, q in margins.items():
            positive(q, f"M_B + A is not positive definite: {name}", "(must be > 0)")
        m_lat, I_lat, K = m + A11, Ixx + A55, K1 + A15
        det = m_lat * I_lat - K * K
        for q in (I_lat / det, K / det, m_lat / det, 1.0 / (m + A33), 1.0 / (Izz + A66)):
            finite(q, "an entry of (M_B + A)^-1")

        # Forces at the steady descent speed (sections 5 and 9).
        S0 = positive(finite(np.pi * D0 ** 2 / 4.0, "the reference area S0 = pi D0^2 / 4"),
                      "the reference area S0 = pi D0^2 / 4", "must be > 0 (it underflows)")
        finite(m * g, "the weight m g")
        finite(0.5 * rho * S0, "the aerodynamic constant rho S0 / 2")
        finite(K1 * g, "the gravity moment about O, z_G m g,")
        V2 = finite(2 * m * g / (rho * S0 * CT0),
                    "the square of the steady descent speed, 2 m g / (rho S0 C_T(0)),")
        V = V2.sqrt()
        # rho S0 V_e^2 / 2 = m g / C_T(0): the form that names the keys the force grows from.
        force = finite(m * g * coefficient / CT0,
                       "the aerodynamic force scale rho S0 V_e^2 / 2 max|C| = m g max|C| / C_T(0)")
        finite(z_cp * force, "the aerodynamic moment scale z_cp m g max|C| / C_T(0)")
        damping = finite(0.25 * rho * S0 * D0 ** 2 * Cmq,
                         "the pitch-damping coefficient rho S0 D0^2 Cmq / 4")
        finite(damping * V, "the pitch-damping moment per rad/s, rho S0 D0^2 Cmq V_e / 4,")
        for q in ((m + A11) * V2, (m + A33) * V2, K * V):
            finite(q, "a momentum term of the Kirchhoff equations at V_e "
                      "((m + A11) V_e^2, (m + A33) V_e^2, (K1 + A15) V_e)")


def _extreme_keys(config: dict) -> list[str]:
    """The key paths of the numbers far from unit scale (beyond 1e+-30), for a refusal of
    the last-line check that no single derived quantity explains."""
    out = []

    def walk(obj, path):
        if isinstance(obj, Mapping):
            for k, v in obj.items():
                walk(v, f"{path}.{k}" if path else k)
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                walk(v, f"{path}[{i}]")
        elif isinstance(obj, float) and obj != 0.0 and not 1e-30 <= abs(obj) <= 1e30:
            out.append(path)

    walk(config, "")
    return out


def _release(system: System):
    """``(aero pieces, V_e, y0, dy/dt)`` at the release state of docs/model.md section 9."""
    from .aero import descent_speed, system_aero_pieces
    from .eom import vector_field
    from .release import initial_state

    y0 = initial_state(system, 30.0)
    return (system_aero_pieces(system).pieces, descent_speed(system), y0,
            vector_field(0.0, y0, system))


#: The compiled release checks, by the system's structure, shapes and dtypes.
_RELEASE_PROGRAMS: dict = {}


def _release_program(system: System):
    """:func:`_release` compiled for ``system``'s structure. Called as a compiled executable,
    it runs as one program even inside a trace or ``jax.ensure_compile_time_eval`` (under
    which a jitted function would run operation by operation, each compiled on its own)."""
    leaves, treedef = jax.tree.flatten(system)
    key = (treedef, tuple(jax.typeof(x) for x in leaves))
    if key not in _RELEASE_PROGRAMS:
        from .compiled import compile_lowered
        _RELEASE_PROGRAMS[key] = compile_lowered(jax.jit(_release).lower(system))
    return _RELEASE_PROGRAMS[key]


_STATE_RATES = ("du/dt", "dv/dt", "dw/dt", "dp/dt", "dq/dt", "dr/dt", "dq0/dt", "dq1/dt",
                "dq2/dt", "dq3/dt", "dx_N/dt", "dy_E/dt", "dz_D/dt")


def _check_release(config: dict, dtype) -> None:
    """Rule 4 of this module's docstring: one evaluation (jitted once per structure) on the
    host's CPU when there is one, concrete even when a system is loaded inside a trace."""
    try:
        host = jax.devices("cpu")[0]
    except RuntimeError:
        host = None
    from .exported import call_stored, store_folder

    with jax.default_device(host):
        with jax.ensure_compile_time_eval():
            system = system_from_config(config, dtype)
        # A command line (compilation cache on) reads the traced program back from disk.
        values = (call_stored("release-check", _release, (system,)) if store_folder()
                  else _release_program(system)(system))
    pieces, V_e, y0, dy = (np.asarray(x) for x in values)
    rows = np.flatnonzero(~np.all(np.isfinite(pieces), axis=-1))
    if rows.size:
        i = int(rows[0])
        raise ConfigError(f"canopy.aero.alpha_deg[{i}], canopy.aero.alpha_deg[{i + 1}]: the "
                          "interpolant of the table between these knots is not finite "
                          "(knots too close together for their values)")
    bad = [] if np.isfinite(V_e) else ["V_e"]
    bad += [f"y0[{i}]" for i in np.flatnonzero(~np.isfinite(y0))]
    bad += [_STATE_RATES[i] for i in np.flatnonzero(~np.isfinite(dy))]
    if bad:
        keys = _extreme_keys(config) or ["bodies", "canopy", "added_mass", "environment"]
        raise ConfigError(f"{', '.join(keys)}: the release state (pitch 30 deg at the steady "
                          f"descent speed) or the vector field there is not finite: "
                          f"{', '.join(bad)}")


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
        ConfigError: (a ``ValueError``) with a one-line message naming the file (if any)
            and the key path; the rules are those of this module's docstring.
    """
    if not isinstance(source, (str, os.PathLike)):
        return _build(source, dtype)
    path = os.fspath(source)
    try:
        with open(path, encoding="utf-8") as f:
            config = json.load(f)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read configuration: {e.strerror or e}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid JSON: nested too deeply") from None
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError, an int of > 4300 digits
        raise ConfigError(one_line(f"{path}: not valid JSON: {e}")) from None
    try:
        return _build(config, dtype)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def _build(config: Any, dtype) -> System:
    dtype = jax.dtypes.canonicalize_dtype(np.float64 if dtype is None else dtype)
    validated = validate_config(config, dtype=dtype)
    _check_release(validated, dtype)
    return system_from_config(validated, dtype)


def personnel(canopy: str = "flat_circular", *, dtype=None, **overrides) -> System:
    """The reference 28 ft personnel parachute with a 100 kg store (docs/model.md section 7).

    Args:
        canopy: ``"flat_circular"`` or ``"aeroconical"``.
        **overrides: flat names (``mu11``, ``mu33``, ``mu55``, ``mu15``, ``mu66``, ``D0``,
            ``Cmq``, ``z_cp``, ``rho``, ``g``, ``wind_ned``, ``formulation``). A ``name`` is
            checked but not kept: labels are not part of a system (use
            :func:`paradyn_jax.presets.personnel_config` for a named configuration).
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


def replace(system: System, **values) -> System:
    """:func:`paradyn_jax.system.replace` (the same names; differentiable, jit- and
    vmap-safe), with the result checked where it is known now (no leaf traced by
    ``jax.jit``, ``jax.grad`` or ``jax.vmap``) by the rules a sweep's cases meet
    (:func:`paradyn_jax.batch.cases.case_validity`: finite values, non-negative masses,
    inertias and added-mass diagonals, ``D0 > 0``, ``rho >= 0``, ``M_B + A`` positive
    definite). A non-physical system is refused with a one-line :class:`ConfigError` that
    names the values given and, where the loader has one, its message for the rule broken.
    This is ``pj.replace``; traced values are not checked."""
    out = _unchecked_replace(system, **values)
    if not values or not known_now(out):
        return out
    from .batch.cases import case_validity

    scalars = {k: np.atleast_1d(np.asarray(v, np.float64)) for k, v in values.items()
               if k != "wind_ned"}
    wind_ok = np.all(np.isfinite(np.asarray(out.wind_ned, np.float64)))
    if wind_ok and bool(case_validity(system, scalars, 1)[0]):
        return out
    given = ", ".join(f"{k}={_show(np.asarray(v).tolist())}" for k, v in values.items())
    try:
        validate_config(to_config(out), dtype=out.D0.dtype)
    except ConfigError as e:
        raise ConfigError(f"replace({given}): {e}") from None
    raise ConfigError(f"replace({given}): makes a non-physical system (the rules of "
                      "paradyn_jax.batch.cases.case_validity)")


def to_config(system: System, name: str = "") -> dict:
    """The configuration dictionary of ``system`` (plain floats; round-trips through
    :func:`load_system`). A table equal to a preset's is written by the preset's name;
    ``name`` is the configuration's free-text name."""
    def f(x):
        return float(np.asarray(x))

    # The body arrays on the host first: indexing a JAX array is one dispatched program each.
    mass, z, Ixx, Izz = (np.asarray(a, float) for a in (system.body_mass, system.body_z,
                                                         system.body_Ixx, system.body_Izz))
    bodies = [{"name": n, "mass": float(mass[i]), "z": float(z[i]), "Ixx": float(Ixx[i]),
               "Izz": float(Izz[i])} for i, n in enumerate(system.body_names)]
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
