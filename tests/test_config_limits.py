"""The loader at the limits of float64 and of JSON's types (docs/model.md section 8).

At every numeric key of the reference configurations (and at every entry of an explicit
aerodynamic table) a huge, tiny, non-finite or wrongly typed value either is refused with a
one-line :class:`paradyn_jax.ConfigError` whose message starts with that key path (alone or
among the keys the offending derived quantity grows from), or gives a system whose descent
speed, release state and vector field there are finite. No other exception may escape."""

import copy
import json
import math

import equinox as eqx
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.errors import ConfigError
from paradyn_jax.presets import AERO_PRESETS, PRESET_ALPHA_DEG, personnel_config


def table_config():
    """The flat circular reference with its table written out and a wind."""
    cfg = personnel_config("flat_circular", wind_ned=[1.0, -2.0, 0.5])
    cfg["canopy"]["aero"] = {"alpha_deg": list(PRESET_ALPHA_DEG),
                             **{k: list(v) for k, v in AERO_PRESETS["flat_circular"].items()}}
    return cfg


CONFIGS = {
    "flat_circular": personnel_config("flat_circular"),
    "aeroconical": personnel_config("aeroconical", Cmq=-0.08, z_cp=0.5, mu15=0.01),
    "table": table_config(),
}

HUGE_TINY = [1e300, 1e308, -1e308, 1e-300, 5e-324, -1e-300]
NON_FINITE = [math.nan, math.inf, -math.inf]
WRONG_TYPES = ["x", None, True, [], {}]
VALUES = HUGE_TINY + NON_FINITE + WRONG_TYPES


def numeric_paths(node, path=""):
    """Every key path of a number in ``node``, as the loader spells it."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from numeric_paths(v, f"{path}.{k}" if path else k)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from numeric_paths(v, f"{path}[{i}]")
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield path


def steps(path):
    """``"bodies[0].mass"`` -> ``["bodies", 0, "mass"]``."""
    out = []
    for part in path.split("."):
        name, *indices = part.replace("]", "").split("[")
        out += [name] + [int(i) for i in indices]
    return out


def with_value(config, path, value):
    cfg = copy.deepcopy(config)
    *parents, last = steps(path)
    node = cfg
    for key in parents:
        node = node[key]
    node[last] = value
    return cfg


CASES = [(name, path, value) for name, cfg in CONFIGS.items()
         for path in numeric_paths(cfg) for value in VALUES]


@eqx.filter_jit
def release(system):
    y0 = pj.initial_state(system, 30.0)
    return pj.descent_speed(system), y0, pj.vector_field(0.0, y0, system)


def check(config, path, where=""):
    """Load ``config``; either a one-line refusal naming ``path`` or a finite release."""
    try:
        system = pj.load_system(config)
    except ConfigError as e:
        message = str(e)
        assert "\n" not in message
        assert message.startswith(where)
        head = message[len(where):].split(": ", 1)[0]
        named = head.split(", ")
        # The key itself, a key above it (a structure refused as a whole) or below it (what
        # the value put there lacks).
        assert any(k == path or k.startswith((path + ".", path + "["))
                   or path.startswith((k + ".", k + "[")) for k in named), message
        return "refused"
    V_e, y0, dy = (np.asarray(x) for x in release(system))
    assert np.isfinite(V_e) and np.all(np.isfinite(y0)) and np.all(np.isfinite(dy)), path
    return "accepted"


@pytest.mark.parametrize("name, path, value", CASES,
                         ids=[f"{n}-{p}-{v!r}" for n, p, v in CASES])
def test_numeric_key_at_the_limits(name, path, value):
    outcome = check(with_value(CONFIGS[name], path, value), path)
    if not isinstance(value, float) or not math.isfinite(value):
        assert outcome == "refused"


def test_the_cases_cover_every_numeric_key():
    paths = {p for n, p, v in CASES if n == "table"}
    assert len(paths) == 4 * 3 + 3 + 45 + 5 + 2 + 3
    assert len(CASES) == (25 + 25 + 70) * len(VALUES)


# -- the structure: numbers where strings or sections go, and the other way round ----------

STRUCTURAL = ["name", "bodies", "bodies[1]", "bodies[2].name", "canopy", "canopy.aero",
              "canopy.aero.alpha_deg", "canopy.aero.CT", "canopy.aero.CN", "added_mass",
              "formulation", "environment", "environment.wind_ned"]
STRUCTURAL_VALUES = [5, 1.5, 1e308, "x", None, True, [], {}, [1.0, 2.0, 3.0]]
STRUCTURAL_CASES = [(p, v) for p in STRUCTURAL for v in STRUCTURAL_VALUES]


@pytest.mark.parametrize("path, value", STRUCTURAL_CASES,
                         ids=[f"{p}-{v!r}" for p, v in STRUCTURAL_CASES])
def test_structural_key_with_a_wrong_type(path, value):
    check(with_value(CONFIGS["table"], path, value), path)


def test_the_refusals_named_in_the_issue():
    cases = {"bodies[0].z": 1e308, "environment.g": 1e306, "canopy.D0": 1e300,
             "canopy.Cmq": 1e308, "canopy.z_cp": 1e306, "added_mass.mu66": 1e308}
    for path, value in cases.items():
        with pytest.raises(ConfigError, match="is not finite") as info:
            pj.load_system(with_value(CONFIGS["flat_circular"], path, value))
        assert path in str(info.value).split(": ")[0]
    with pytest.raises(ConfigError, match=r"^environment\.rho: must be > 0"):
        pj.load_system(with_value(CONFIGS["flat_circular"], "environment.rho", 0.0))
    with pytest.raises(ConfigError, match=r"^environment\.g: must be >= 0"):
        pj.load_system(with_value(CONFIGS["flat_circular"], "environment.g", -9.8))
    with pytest.raises(ConfigError, match=r"^canopy\.aero\.CT\[0\]: must be > 0"):
        pj.load_system(with_value(CONFIGS["table"], "canopy.aero.CT[0]", 0.0))
    # No gravity is a fall without weight: finite, accepted.
    assert check(with_value(CONFIGS["flat_circular"], "environment.g", 0.0), "environment.g") \
        == "accepted"


def test_json_beyond_python_floats(tmp_path):
    """What only a file can hold: integers beyond float range, NaN literals, deep nesting,
    another top-level type, bytes that are not UTF-8."""
    base = json.dumps(CONFIGS["flat_circular"])
    files = {
        "huge_int.json": (base.replace('"z": 0.5', '"z": 1' + "0" * 400),
                          "bodies[0].z: must be a finite number"),
        "too_many_digits.json": (base.replace('"z": 0.5', '"z": 1' + "0" * 5000),
                                 "not valid JSON"),
        "nan.json": (base.replace('"mu11": 0.2', '"mu11": NaN'),
                     "added_mass.mu11: must be a finite number, got NaN"),
        "overflow.json": (base.replace('"g": 9.80665', '"g": 1e999'),
                          "environment.g: must be a finite number, got Infinity"),
        "deep.json": ("[" * 100_000 + "]" * 100_000, "not valid JSON"),
        "list.json": ("[1, 2]", "<config>: must be a JSON object"),
        "latin1.json": (b'{"name": "\xe9"}', "not valid JSON"),
    }
    for name, (text, message) in files.items():
        path = tmp_path / name
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text)
        with pytest.raises(ConfigError) as info:
            pj.load_system(path)
        assert str(info.value).startswith(f"{path}: ") and message in str(info.value), name
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match=r"^<config>: must be a JSON object"):
        pj.load_system([1, 2])
    with pytest.raises(ConfigError, match=r"cannot read configuration"):
        pj.load_system(tmp_path)  # a folder


def test_a_float32_system_refuses_what_float32_cannot_hold():
    import jax.numpy as jnp

    cfg = with_value(CONFIGS["flat_circular"], "bodies[0].z", 1e100)
    assert pj.load_system(cfg).body_z.dtype == jnp.float64
    with pytest.raises(ConfigError, match=r"^bodies\[0\]\.z: is beyond the range of float32"):
        pj.load_system(cfg, dtype=jnp.float32)
