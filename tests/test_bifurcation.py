"""Stability maps: every steady descent, Hopf points, periodic orbits and their Floquet
multipliers, the derivative of a Hopf point, and ``paradyn bifurcation``.

Independent answers: the zeros of the C_N table (a knot), the linearisation of
:func:`paradyn_jax.stability.linearize` on both sides of a Hopf point, central finite
differences of the Hopf location, and the settled cycle of a long simulation."""

import json

import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax import stability as st
from paradyn_jax.kinematics import euler_angles
from paradyn_jax.presets import personnel_config
from paradyn_jax.stability.continuation import block_eigenvalues, newton_trim
from paradyn_jax.stability.hopf import refine_hopf


@pytest.fixture(scope="module")
def system():
    """The flat circular personnel parachute (mu11 0.2, mu33 0.4, Cmq -0.08)."""
    return pj.load_system(personnel_config("flat_circular", Cmq=-0.08))


@pytest.fixture(scope="module")
def lateral_hopf(system):
    """The Hopf points of the glide over mu33 in [0.25, 0.45] (the lateral pair crosses)."""
    return pj.hopf_points(system, "mu33", 0.25, 0.45)


@pytest.fixture(scope="module")
def cycle_system(system):
    return pj.replace(system, mu33=0.6)


@pytest.fixture(scope="module")
def orbit(cycle_system):
    """The planar cycle a 30 deg release settles on at mu33 0.6 (the trim is stable in the
    plane there: the pendulum Hopf point is near 0.79)."""
    return pj.periodic_orbit(cycle_system, theta0_deg=30.0, planar=True, t_settle=120.0)


def test_baseline_trim_and_modes(system):
    eqs = pj.equilibria(system)
    glide = next(e for e in eqs if e["kind"] == "glide" and e["sense"] == 1)
    assert glide["alpha_deg"] == pytest.approx(13.32, abs=0.01)
    pend = next(m for m in glide["modes"] if m["name"] == "pendulum")
    assert pend["damping_ratio"] == pytest.approx(0.378, abs=1e-3)
    assert pend["period_s"] == pytest.approx(5.68, abs=0.01)
    lat = [m for m in glide["modes"] if m["plane"] == "lateral" and m["kind"] == "oscillatory"]
    assert lat[0]["eigenvalue"] == pytest.approx([0.094, 0.977], abs=1e-3)
    assert not glide["stable"]
    # the mirror glide, vertical and inverted descent are there too
    kinds = sorted((e["kind"], e["sense"]) for e in eqs)
    assert kinds == [("glide", -1), ("glide", 1), ("inverted_descent", 1),
                     ("vertical_descent", 1)]


def test_equilibria_with_equal_added_masses_at_the_zeros_of_CN(system):
    # A33 = A11: no Munk moment; z_cp = 0 and theta = 0 at C_N = 0: no other moment either,
    # so every steady descent sits at a zero of C_N. The flat circular table has its
    # interior zero at the 15 deg knot (and zeros at 0 and 180 deg).
    eqs = pj.equilibria(pj.replace(system, mu33=0.2))
    alphas = sorted({round(e["alpha_deg"], 6) for e in eqs})
    assert alphas == pytest.approx([0.0, 15.0, 180.0], abs=1e-7)
    for e in eqs:
        assert abs(e["cn"]) < 1e-10 and e["residual"] < 1e-9
    glides = [e for e in eqs if e["kind"] == "glide"]
    assert sorted(e["sense"] for e in glides) == [-1, 1]
    assert glides[0]["theta_deg"] == pytest.approx(-glides[1]["theta_deg"], abs=1e-9)


def test_hopf_point_where_the_pair_crosses(system, lateral_hopf):
    assert len(lateral_hopf) == 1
    h = lateral_hopf[0]
    assert h["plane"] == "lateral" and h["value"] == pytest.approx(0.335, abs=2e-3)
    assert abs(h["eigenvalue"][0]) < 1e-10 and h["omega_rad_s"] > 0.5
    signs = []
    for delta in (-1e-3, 1e-3):
        p = h["value"] + delta
        _x, d, ok = newton_trim(system, h["trim"]["x"], "mu33", p)
        assert ok and np.max(np.abs(d.F)) < 1e-9
        lam = block_eigenvalues(d.A)["lateral"]   # the nine-state linearisation there
        near = lam[np.argmin(np.abs(lam - 1j * h["omega_rad_s"]))]
        assert abs(near.imag - h["omega_rad_s"]) < 1e-2
        assert abs(near.real - delta * h["crossing_speed"]) < 1e-5
        signs.append(np.sign(near.real))
    assert signs == [-1.0, 1.0]  # stable below, unstable above
    assert h["unstable_side"] == "above"


def test_hopf_location_gradient_against_finite_differences(system, lateral_hopf):
    h = lateral_hopf[0]
    for other, step in (("Cmq", 1e-5), ("mu11", 1e-5)):
        g = st.hopf_gradient(system, h, other)
        base = float(pj.value(system, other))
        at = []
        for sgn in (-1, 1):
            s = pj.replace(system, **{other: base + sgn * step})
            r = refine_hopf(s, "mu33", h["value"], h["trim"]["x"], h["plane"],
                            complex(*h["eigenvalue"]))
            at.append((r["value"], r["omega_rad_s"]))
        fd = (at[1][0] - at[0][0]) / (2 * step)
        fd_omega = (at[1][1] - at[0][1]) / (2 * step)
        assert g["dvalue"] == pytest.approx(fd, rel=1e-5, abs=1e-7)
        assert g["domega"] == pytest.approx(fd_omega, rel=1e-4, abs=1e-6)


def _settled_metrics(ts, theta):
    """Period (maxima, parabola-refined) and half peak-to-peak of theta over the last
    period of a record."""
    i = np.flatnonzero((theta[1:-1] > theta[:-2]) & (theta[1:-1] >= theta[2:])) + 1
    def peak(k):
        y0, y1, y2 = theta[k - 1], theta[k], theta[k + 1]
        d = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
        return ts[k] + d * (ts[1] - ts[0]), y1 - 0.25 * (y0 - y2) * d
    (t_a, _), (t_b, top) = peak(i[-2]), peak(i[-1])
    last = theta[(ts >= t_a) & (ts <= t_b)]
    return t_b - t_a, 0.5 * (top - np.min(last))


def test_periodic_orbit_against_a_long_simulation(cycle_system, orbit):
    assert orbit.planar and orbit.residual < 1e-8
    ts = np.linspace(0.0, 120.0, 6001)
    y0 = pj.initial_state(cycle_system, theta0_deg=30.0)
    sol = pj.simulate(cycle_system, y0, ts)
    theta = np.degrees(np.asarray(euler_angles(sol.ys[:, 6:10])[:, 1]))
    period, amplitude = _settled_metrics(ts, theta)
    assert orbit.period_s == pytest.approx(period, abs=2e-3)
    assert orbit.amplitude_deg == pytest.approx(amplitude, abs=0.01)
    assert 5.0 < orbit.amplitude_deg < 30.0
    # one period from y0 comes back to y0 (up to heading and drift)
    back = pj.simulate(cycle_system, orbit.y0, np.linspace(0.0, orbit.period_s, len(ts)))
    assert np.asarray(back.ys[-1, :6]) == pytest.approx(orbit.y0[:6], abs=1e-6)
    # the trim is stable in the plane there: a stable trim and a stable cycle coexist
    pend = next(m for e in pj.equilibria(cycle_system) if e["kind"] == "glide"
            for m in e["modes"] if m["name"] == "pendulum")
    assert pend["stable"] and orbit.stable


def test_trivial_floquet_multiplier(orbit):
    mult = orbit.floquet_multipliers
    assert len(mult) == 4
    assert np.min(np.abs(mult - 1.0)) < 1e-6
    # the flow direction is its eigenvector: M f(x0) = f(x0)
    x0 = orbit.x0
    f0 = orbit.flow_direction
    Mf = orbit.monodromy @ f0
    assert np.linalg.norm(Mf - f0) < 1e-6 * np.linalg.norm(f0)
    assert x0[4] == pytest.approx(0.0, abs=1e-9)  # the phase condition: q = 0 at the start
    # lateral block: the conserved spin and the turn about the axis give two more ones
    assert np.sum(np.abs(orbit.lateral_multipliers - 1.0) < 1e-5) == 2


def test_cli_bifurcation_json_and_errors(flat_circular_config, tmp_path, capsys, lateral_hopf):
    from paradyn_jax.cli import main

    out = tmp_path / "bif.json"
    fig = tmp_path / "bif.png"
    rc = main(["bifurcation", flat_circular_config, "--param", "mu33=0.25:0.45",
               "--no-cycles", "--json", str(out), "--plot", str(fig)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert [h["value"] for h in result["hopf_points"]] == pytest.approx(
        [h["value"] for h in lateral_hopf], abs=1e-9)
    assert result["param"] == {"name": "mu33", "lo": 0.25, "hi": 0.45}
    assert len(result["branch"]["values"]) == len(result["branch"]["stable"]) > 3
    assert fig.stat().st_size > 1000
    capsys.readouterr()
    rc = main(["bifurcation", flat_circular_config, "--param", "nope=0:1"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "nope" in err
    rc = main(["bifurcation", flat_circular_config, "--param", "mu33=1:0"])
    assert rc == 2
