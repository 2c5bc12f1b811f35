"""Configuration loading (docs/model.md section 8): defaults, round trip, and every refusal with a
message that names the key path."""

import copy
import json

import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.config import preset_name
from paradyn_jax.presets import personnel_config

BASE = personnel_config("flat_circular", Cmq=-0.08)


def edited(edit):
    cfg = copy.deepcopy(BASE)
    edit(cfg)
    return cfg


def test_defaults_fill_optional_keys():
    cfg = copy.deepcopy(BASE)
    del cfg["formulation"], cfg["environment"], cfg["canopy"]["Cmq"], cfg["canopy"]["z_cp"]
    for k in ("mu55", "mu15", "mu66"):
        del cfg["added_mass"][k]
    s = pj.load_system(cfg)
    assert s.formulation == "kirchhoff"
    assert float(s.mu55) == 0.01 and float(s.mu15) == 0.0 and float(s.mu66) == 0.0
    assert float(s.rho) == 1.225 and float(s.g) == 9.80665 and float(s.Cmq) == 0.0


def test_round_trip_through_to_config(tmp_path):
    s = pj.personnel("aeroconical", mu11=0.3, mu15=0.01, Cmq=-0.02)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(pj.to_config(s)))
    s2 = pj.load_system(path)
    assert pj.to_config(s2) == pj.to_config(s)
    table = {"alpha_deg": [0, 30, 90, 180], "CT": [0.8, 0.6, 0.0, -0.4], "CN": [0, 0.2, 0.3, 0]}
    s3 = pj.load_system(edited(lambda c: c["canopy"].__setitem__("aero", table)))
    assert preset_name(s3) is None and preset_name(s) == "aeroconical"
    assert pj.to_config(s3)["canopy"]["aero"] == {k: [float(v) for v in vs] for k, vs in table.items()}


def test_personnel_mass_properties():
    s = pj.personnel()
    assert float(s.mass) == pytest.approx(109.0)
    assert float(s.K1) == pytest.approx(6 * 0.5 + 3 * 4.3 + 100 * 8.5)
    assert float(s.Ixx) == pytest.approx(17 + 13.3 + 12 + 6 * 0.25 + 3 * 4.3**2 + 100 * 8.5**2)
    assert float(s.Izz) == pytest.approx(41.0)
    assert float(s.z_store) == 8.5


REFUSALS = [
    ("unknown key", lambda c: c["canopy"].__setitem__("Cmq_typo", 1), "canopy.Cmq_typo: unknown key"),
    ("unknown top key", lambda c: c.__setitem__("extra", 1), "extra: unknown key"),
    ("missing key", lambda c: c["added_mass"].pop("mu33"), "added_mass.mu33: missing required key"),
    ("missing section", lambda c: c.pop("canopy"), "canopy: missing required key"),
    ("wrong type", lambda c: c["added_mass"].__setitem__("mu33", "0.4x"),
     'added_mass.mu33: must be a finite number, got "0.4x"'),
    ("bool is not a number", lambda c: c["canopy"].__setitem__("D0", True), "canopy.D0: must be a finite number"),
    ("non-finite", lambda c: c["environment"].__setitem__("rho", float("nan")),
     "environment.rho: must be a finite number"),
    ("infinite", lambda c: c["bodies"][1].__setitem__("z", float("inf")), "bodies[1].z: must be a finite number"),
    ("negative mass", lambda c: c["bodies"][0].__setitem__("mass", -1.0), "bodies[0].mass: must be >= 0, got -1.0"),
    ("negative inertia", lambda c: c["bodies"][2].__setitem__("Izz", -4.0), "bodies[2].Izz: must be >= 0"),
    ("no store", lambda c: c["bodies"][2].__setitem__("name", "payload"),
     'bodies: exactly one body must be named "store"'),
    ("two stores", lambda c: c["bodies"][0].__setitem__("name", "store"), "bodies[2].name: duplicate body name"),
    ("wind length", lambda c: c["environment"].__setitem__("wind_ned", [1, 2]),
     "environment.wind_ned: must have 3 entries"),
    ("unknown preset", lambda c: c["canopy"].__setitem__("aero", "ringsail"), 'canopy.aero: unknown preset'),
    ("table short of 180", lambda c: c["canopy"].__setitem__(
        "aero", {"alpha_deg": [0, 30, 90], "CT": [0.8, 0.6, 0], "CN": [0, 0.2, 0]}),
     "canopy.aero.alpha_deg[2]: must be 180"),
    ("table not increasing", lambda c: c["canopy"].__setitem__(
        "aero", {"alpha_deg": [0, 30, 30, 180], "CT": [0.8, 0.6, 0.5, -0.4], "CN": [0, 0.2, 0.2, 0]}),
     "canopy.aero.alpha_deg[1], canopy.aero.alpha_deg[2]: must be strictly increasing"),
    ("table lengths", lambda c: c["canopy"].__setitem__(
        "aero", {"alpha_deg": [0, 30, 180], "CT": [0.8, 0.6], "CN": [0, 0.2, 0]}),
     "canopy.aero.alpha_deg, canopy.aero.CT: must have as many entries, have 3 and 2"),
    ("CN at zero", lambda c: c["canopy"].__setitem__(
        "aero", {"alpha_deg": [0, 30, 180], "CT": [0.8, 0.6, -0.4], "CN": [0.1, 0.2, 0]}),
     "canopy.aero.CN[0]: must be 0"),
    ("mu15 with tory_ayres", lambda c: (c.__setitem__("formulation", "tory_ayres"),
                                        c["added_mass"].__setitem__("mu15", 0.01)),
     'added_mass.mu15: must be 0 with formulation "tory_ayres"'),
    ("unknown formulation", lambda c: c.__setitem__("formulation", "lester"), "formulation: must be one of"),
    ("not positive definite", lambda c: c["added_mass"].__setitem__("mu15", 2.0),
     "added_mass.mu15: M_B + A is not positive definite: lateral determinant"),
    ("negative ratio", lambda c: c["added_mass"].__setitem__("mu11", -0.1), "added_mass.mu11: must be >= 0"),
    ("zero diameter", lambda c: c["canopy"].__setitem__("D0", 0.0), "canopy.D0: must be > 0"),
    ("bodies not a list", lambda c: c.__setitem__("bodies", {}), "bodies: must be a non-empty list"),
]


@pytest.mark.parametrize("what, edit, message", REFUSALS, ids=[r[0] for r in REFUSALS])
def test_refusal_names_the_key(what, edit, message):
    with pytest.raises(ValueError) as info:
        pj.load_system(edited(edit))
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"bad\.json: not valid JSON"):
        pj.load_system(bad)
    with pytest.raises(ValueError, match=r"missing\.json: cannot read"):
        pj.load_system(tmp_path / "missing.json")
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(edited(lambda c: c["added_mass"].__setitem__("mu11", None))))
    with pytest.raises(ValueError, match=r"wrong\.json: added_mass\.mu11: must be a finite number, got null"):
        pj.load_system(wrong)


def test_replace_is_differentiable_and_checks_names():
    import jax
    s = pj.personnel()
    s2 = pj.replace(s, mu11=0.33, store_mass=90.0)
    assert float(s2.mu11) == 0.33 and float(s2.mass) == pytest.approx(99.0)
    g = jax.grad(lambda m: pj.replace(s, store_mass=m).mass)(100.0)
    assert float(g) == 1.0
    with pytest.raises(ValueError, match="unknown system value 'mu12'"):
        pj.replace(s, mu12=1.0)
    assert np.asarray(s.body_mass).tolist() == [6.0, 3.0, 100.0]  # original untouched
