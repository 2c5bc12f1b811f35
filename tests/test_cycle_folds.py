"""Folds of planar cycles located exactly, their derivatives by the implicit function theorem
and the fold-of-cycles curve traced by continuation.

Independent answers: the Floquet multipliers at the fold (a double multiplier 1, which the
bordered condition does not use), two cycles shot on one side of the fold, central finite
differences of the located fold, and the chords between neighbouring points of the curve."""

import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax import stability as st
from paradyn_jax.presets import personnel_config
from paradyn_jax.stability import cycle_folds as cf
from paradyn_jax.stability.periodic import PLANAR, shoot


@pytest.fixture(scope="module")
def system():
    """The flat circular personnel parachute (mu11 0.2, mu33 0.4, Cmq -0.08)."""
    return pj.load_system(personnel_config("flat_circular", Cmq=-0.08))


@pytest.fixture(scope="module")
def fold(system):
    """The fold in mu33 of the release's planar cycles, from a start rounded to two
    decimals (mu33 0.46, period 6.07 s; the cycle swings through theta 0.25 rad)."""
    guess = {"value": 0.46, "period_s": 6.07,
             "x0": np.array([-1.66, 0.0, 6.13, 0.0, 0.0, 0.0, 0.25, 0.0])}
    return cf.locate_cycle_fold(system, "mu33", guess)


def test_fold_is_where_a_second_multiplier_reaches_one(fold):
    assert fold["shooting_residual"] < 1e-9 and fold["fold_residual"] < 1e-6
    assert 0.4 < fold["value"] < 0.5 and 10.0 < fold["amplitude_deg"] < 20.0
    assert abs(fold["x0"][4]) < 1e-9                   # the phase condition
    # At a fold of cycles the trivial multiplier 1 is double (a Jordan block: the pair
    # splits by about the square root of the integration's noise).
    mult = np.asarray(fold["floquet_multipliers"])
    assert np.sum(np.abs(mult - 1.0) < 1e-3) == 2
    assert np.sum(np.abs(mult - 1.0) < 0.1) == 2        # the other two are well away


def test_two_cycles_just_past_the_fold(system, fold):
    """Above the fold (the side the release's cycles live on) two cycles, one on each side
    of the fold's cycle along the null direction; they coalesce at the fold."""
    J = np.asarray(fold["shooting_jacobian"])
    scale = np.array([6.0, 6.0, 0.3, 0.3, 6.0])
    v = np.linalg.svd(J * scale)[2][-1] * scale       # the null vector, unscaled
    v = v / np.max(np.abs(v[:4] / scale[:4]))
    delta = 1e-3
    s = pj.replace(system, mu33=fold["value"] + delta)
    amps = []
    for sign in (-1.0, 1.0):
        x0 = np.asarray(fold["x0"], dtype=float).copy()
        step = sign * 0.02 * v
        x0[np.array(PLANAR)] += step[:4]
        orbit = shoot(s, x0, fold["period_s"] + step[4], name="mu33")
        amps.append(orbit.amplitude_deg)
    assert amps[0] != pytest.approx(amps[1], abs=0.05)
    assert min(amps) < fold["amplitude_deg"] < max(amps)


@pytest.mark.parametrize("other", ["Cmq", "mu11"])
def test_fold_sensitivity_against_finite_differences(system, fold, other):
    d = cf.fold_sensitivity(system, fold, "mu33", other)
    base, step = float(pj.value(system, other)), 1e-4
    at = [cf.locate_cycle_fold(pj.replace(system, **{other: base + sgn * step}), "mu33",
                               fold)["value"] for sgn in (-1, 1)]
    fd = (at[1] - at[0]) / (2 * step)
    assert d == pytest.approx(fd, rel=1e-4)
    assert abs(d) > 0.1                                   # the fold does move


def test_fold_curve_by_continuation(system, fold):
    curve = st.fold_of_cycles_curve(
        system, "mu33", (0.4, 0.6), "mu11", (0.2, 0.26), fold, sensitivities=("Cmq",),
        ds=0.35, ds_max=0.5, max_points=5)
    pts = curve["points"]
    assert 2 < len(pts) < 5 and set(curve) >= {"names", "points", "period_s",
                                                 "amplitude_deg", "slope", "sensitivities"}
    assert pts[0] == pytest.approx([fold["value"], 0.2], abs=1e-12)
    assert pts[-1][1] == pytest.approx(0.26, abs=1e-12)   # ends on the box's edge
    assert curve["ends"] == ("box", "box")
    assert np.all(np.diff(pts[:, 1]) > 0) and np.all(curve["fold_residual"] < 1e-6)
    # The tangent of the implicit function theorem against the chords of the curve.
    chords = np.diff(pts[:, 0]) / np.diff(pts[:, 1])
    mid = 0.5 * (curve["slope"][1:] + curve["slope"][:-1])
    assert chords == pytest.approx(mid, rel=2e-3)
    assert curve["slope"][0] == pytest.approx(cf.fold_sensitivity(system, fold, "mu33",
                                                                  "mu11"), rel=1e-6)
    assert curve["sensitivities"]["Cmq"].shape == (len(pts),)


def test_fold_errors(system, fold):
    from paradyn_jax.errors import ParadynError

    with pytest.raises(ParadynError, match="own value"):
        cf.fold_sensitivity(system, fold, "mu33", "mu33")
    with pytest.raises(ParadynError, match="nope"):
        cf.fold_sensitivity(system, fold, "mu33", "nope")
    with pytest.raises(ParadynError, match="differ"):
        cf.trace_fold_of_cycles(system, ("mu33", "mu33"), ((0, 1), (0, 1)), fold)


def test_cli_refuses_a_negative_fold_points(flat_circular_config, capsys):
    from paradyn_jax.cli import main

    rc = main(["bifurcation", flat_circular_config, "--param", "mu33=0:1", "--param2",
               "mu11=0:0.5", "--fold-points", "-1"])
    err = capsys.readouterr().err
    assert rc == 2 and "--fold-points" in err and len(err.strip().splitlines()) == 1


def test_diagram_lines_meet_where_stability_changes():
    from paradyn_jax.cli.bifurcation import _split_at_changes

    x = np.array([0.0, 0.1, 0.2, 0.3])
    flags = np.array([True, True, False, False])
    xs, ys, fs = _split_at_changes(x, np.zeros(4), flags, lambda i: (0.1234, 0.0))
    solid = xs[fs & np.isfinite(ys)]
    dashed = xs[~fs & np.isfinite(ys)]
    # the stable line ends and the unstable one starts exactly at the joint (a Hopf point)
    assert solid.max() == dashed.min() == 0.1234
    assert list(xs[fs]) == [0.0, 0.1, 0.1234] and list(xs[~fs]) == [0.1234, 0.2, 0.3]


def test_cli_fold_record_carries_its_sensitivities(system, fold):
    import json

    from paradyn_jax.cli.bifurcation import FOLD_KEYS, located_fold, plain
    from paradyn_jax.io import json_safe

    secant = {"value": fold["value"] + 1e-6, "period_s": fold["period_s"], "x0": fold["x0"]}
    rec = located_fold(system, "mu33", secant, ("Cmq", "mu33", "nope"), log=lambda s: None)
    assert rec["value"] == pytest.approx(fold["value"], abs=1e-9)
    assert set(rec["sensitivities"]) == {"Cmq"}             # not its own value, known names
    assert rec["sensitivities"]["Cmq"] == pytest.approx(
        cf.fold_sensitivity(system, fold, "mu33", "Cmq"), rel=1e-5)
    out = json.loads(json.dumps(json_safe(plain({k: rec[k] for k in FOLD_KEYS}))))
    assert out["sensitivities"]["Cmq"] < 0 and out["fold_residual"] < 1e-6


def test_the_planar_only_flow_keeps_the_planar_block(system, fold):
    """The fold's solves leave the lateral block out of the step-size control: the planar
    monodromy, d x / d p and the end state agree with the full solve's to its tolerance."""
    from paradyn_jax.stability.periodic import SHOOTING, _flow_np

    s = pj.replace(system, mu33=fold["value"])
    args = (s, fold["x0"], fold["period_s"], "mu33", fold["value"], SHOOTING)
    full, planar = _flow_np(*args), _flow_np(*args, planar_only=True)
    P = np.array(PLANAR)
    assert full.ok and planar.ok
    np.testing.assert_allclose(planar.M[np.ix_(P, P)], full.M[np.ix_(P, P)], rtol=0,
                               atol=1e-7 * np.max(np.abs(full.M[np.ix_(P, P)])))
    np.testing.assert_allclose(planar.dp[P], full.dp[P], rtol=0,
                               atol=1e-7 * np.max(np.abs(full.dp[P])))
    np.testing.assert_allclose(planar.end, full.end, rtol=0, atol=1e-9)
