"""The identifiability report of a fit (fit.statistics) and the aerodynamic-table scales
(fit.parameters): the combination the data cannot separate, the condition number and the
correlations against a brute-force Fisher matrix, and CN_scale / CT_scale.

Tiny records (a few seconds at 10-20 Hz): each test compiles one small residual program.
"""

import json
import math

import numpy as np
import pytest

import paradyn_jax as pj
from fit.errors import FitError
from fit.identify import identify
from fit.options import FitOptions
from fit.parameters import (TABLE_SCALES, ParameterSpec, apply_physical, free_names,
                            nominal_value, parameter_scale, physical_to_internal, scale_table)
from fit.problem import Problem
from fit.statistics import (combination_text, lag1_autocorrelation, parameter_statistics,
                            runs_z, whiteness)
from fit.synth import synthesize
from paradyn_jax.eom import vector_field
from paradyn_jax.presets import personnel_config
from paradyn_jax.solver_config import FIT

TIGHT = FIT.replace(rtol=1e-10, atol=1e-12, max_steps=20000)


@pytest.fixture(scope="module")
def truth_system():
    return pj.personnel("flat_circular", Cmq=-0.08, mu11=0.2, mu33=0.4)


# -- a product the data cannot separate -----------------------------------------------------

@pytest.fixture(scope="module")
def axial_drop(truth_system):
    """Vertical descent released 30 % above the descent speed: at alpha = 0 the only force
    that depends on the free set is the drag ``rho S0 CT_scale CT(0) V^2 / 2``, so ``rho`` and
    ``CT_scale`` enter as a product (the normal force, the pitch damping and the added mass
    do not act)."""
    from fit.droptest import DropTest, Signal
    from fit.signals import model_signals
    t = np.arange(81) / 20.0
    y0 = np.asarray(pj.initial_state(truth_system, 0.0)).copy()
    y0[2] *= 1.3
    sol = pj.simulate(truth_system, y0, t, config=TIGHT)
    clean = model_signals(truth_system, sol.ys, ("pos_ned", "vel_ned"))
    rng = np.random.default_rng(0)
    sigma = {"pos_ned": 0.5, "vel_ned": 0.1}
    signals = {n: Signal.of(n, np.asarray(clean[n]) + s * rng.standard_normal((t.size, 3)), s)
               for n, s in sigma.items()}
    return DropTest(time=t, signals=signals, config=pj.to_config(truth_system),
                    initial_state=y0)


def test_product_degeneracy_is_found(axial_drop):
    """The least-determined combination is the analytic null direction
    ``ln rho - ln CT_scale`` (log coordinates of both, so equal and opposite), and the fit
    warns that the free set is not identifiable, naming it."""
    res = identify([axial_drop], ["rho", "CT_scale"],
                   options=FitOptions(scan=False, solver_config=TIGHT))
    v = np.array([res.weak_direction["rho"], res.weak_direction["CT_scale"]])
    analytic = np.array([1.0, -1.0]) / math.sqrt(2.0)
    assert abs(v @ analytic) > 0.999, v
    assert res.weak_combination in ("0.71 rho - 0.71 CT_scale", "0.71 rho - 0.70 CT_scale",
                                    "0.70 rho - 0.71 CT_scale")
    assert res.condition_number > 1e10
    assert not res.identifiable
    assert any("not identifiable" in w and "rho" in w and "CT_scale" in w and
               res.weak_combination in w for w in res.warnings), res.warnings
    # ... while the product itself is determined: rho * CT_scale stays at the truth's.
    assert res.values["rho"] * res.values["CT_scale"] == pytest.approx(1.225, rel=2e-2)
    text = res.summary()
    assert "least determined: " + res.weak_combination in text
    data = json.loads(json.dumps(res.to_json(), allow_nan=False))
    assert data["identifiability"]["weak_combination"] == res.weak_combination
    assert set(data["identifiability"]["weak_direction"]) == {"rho", "CT_scale"}


def test_combination_text():
    assert combination_text(["mu11", "mu33"], [0.707, -0.704]) == "0.71 mu11 - 0.70 mu33"
    assert combination_text(["a", "b", "c"], [-0.6, 0.001, 0.8]) == "-0.60 a + 0.80 c"
    assert combination_text(["a"], [0.0]) == "0"


# -- condition number and correlations against a brute-force Fisher matrix -------------------

@pytest.fixture(scope="module")
def tiny_problem(truth_system):
    """Three free physical parameters and a free initial state (9 nuisance entries) over
    3 s at 10 Hz."""
    drop = synthesize(truth_system, theta0_deg=30.0, phi0_deg=10.0, t1=3.0, rate=10.0,
                      seed=7, signals=("theta", "phi", "q", "vel_ned"),
                      include_initial_state=False)
    return Problem([drop], ["mu11", "mu33", "Cmq"], config=TIGHT)


def _central_jacobian(fn, x, h=1e-4):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2 * h))
    return np.stack(cols, axis=1)


def test_statistics_match_brute_force_fisher(tiny_problem):
    import jax
    import jax.numpy as jnp
    pr = tiny_problem
    x = pr.x_from({"mu11": 0.21, "mu33": 0.38, "Cmq": -0.07})
    out = pr.evaluate(x)
    st = parameter_statistics(pr, x, out)
    fn = jax.jit(pr.residual_fn())
    used = np.asarray(out["used"], bool)
    J = _central_jacobian(lambda z: fn(jnp.asarray(z)), x)[used]
    # Central differences through an adaptive solver (rtol 1e-10): agreement to ~1e-4.
    assert np.allclose(J, pr.jacobian(out)[used], rtol=1e-3, atol=2e-4 * np.abs(J).max())
    F = J.T @ J
    P = pr.n_phys
    S = F[:P, :P] - F[:P, P:] @ np.linalg.solve(F[P:, P:], F[P:, :P])    # nuisance marginalised
    values = pr.physical(x)
    scale = np.array([parameter_scale(s, values[s.name]) for s in pr.specs])
    Sn = S * np.outer(scale, scale)
    eig, vec = np.linalg.eigh(Sn)
    assert st["cond"] == pytest.approx(eig[-1] / eig[0], rel=1e-3)
    assert np.allclose(st["eigenvalues"], eig, rtol=1e-3)
    assert abs(vec[:, 0] @ st["weak_direction"]) == pytest.approx(1.0, abs=1e-6)
    r = np.asarray(out["r"])[used]
    s2 = float(r @ r) / (r.size - pr.n_x)
    assert st["s2"] == pytest.approx(s2)
    D = pr.physical_jacobian(x)
    C = D @ (s2 * np.linalg.inv(S)) @ D.T
    std = np.sqrt(np.diag(C))
    assert np.allclose(st["std"], std, rtol=1e-3)
    assert np.allclose(st["corr"], C / np.outer(std, std), atol=1e-4)
    full = s2 * np.linalg.inv(F)
    assert np.allclose(st["nuisance_std"], np.sqrt(np.diag(full)[P:]), rtol=1e-3)
    assert st["worst_rel_std"] == pytest.approx(math.sqrt(s2 / eig[0]), rel=1e-3)


def test_whiteness_measures():
    rng = np.random.default_rng(1)
    white = rng.standard_normal(4000)
    assert abs(lag1_autocorrelation(white)) < 0.06
    assert abs(runs_z(white)) < 4
    red = np.convolve(white, np.ones(20) / 20, mode="same")      # correlated over 20 samples
    assert lag1_autocorrelation(red) > 0.9
    assert runs_z(red) < -10
    w = whiteness(np.stack([white, red, np.where(np.arange(4000) % 20 == 0, white, np.nan)],
                           axis=1))
    assert w["white"] == [True, False, True]
    assert w["n"] == [4000, 4000, 200]


# -- the aerodynamic-table scales ------------------------------------------------------------

def test_table_scales_round_trip(truth_system):
    import jax.numpy as jnp
    assert set(TABLE_SCALES) == {"CN_scale", "CT_scale"}
    assert {"CN_scale", "CT_scale", "mu55", "mu15", "mu66", "z_cp"} <= set(free_names(
        truth_system))
    specs = [ParameterSpec.of(n, truth_system) for n in ("CN_scale", "CT_scale", "mu11")]
    assert [s.kind for s in specs] == ["scale", "scale", "log"]
    assert nominal_value(truth_system, "CN_scale") == 1.0
    values = {"CN_scale": 1.3, "CT_scale": 0.85, "mu11": 0.25}
    xi = physical_to_internal(truth_system, specs, values)
    assert xi[:2] == pytest.approx([math.log(1.3), math.log(0.85)])
    system, back = apply_physical(truth_system, specs, jnp.asarray(xi))
    assert {k: float(v) for k, v in back.items()} == pytest.approx(values)
    assert np.allclose(system.aero_CN, 1.3 * np.asarray(truth_system.aero_CN), rtol=1e-14)
    assert np.allclose(system.aero_CT, 0.85 * np.asarray(truth_system.aero_CT), rtol=1e-14)
    assert np.array_equal(system.aero_alpha_deg, truth_system.aero_alpha_deg)
    with pytest.raises(FitError, match="> 0"):
        physical_to_internal(truth_system, specs[:1], {"CN_scale": 0.0})
    # Problem takes the nominal 1 for a scale (the file's table as given).
    drop = synthesize(truth_system, t1=1.0, rate=10.0, signals=("theta",))
    pr = Problem([drop], ["CN_scale", "CT_scale"])
    assert pr.nominal == {"CN_scale": 1.0, "CT_scale": 1.0}


def test_table_scales_change_the_vector_field_as_the_scaled_table(truth_system):
    """A system with CN_scale, CT_scale has the vector field of the configuration whose user
    table is the preset's, the C_N and C_T columns scaled: the interpolant is homogeneous in
    the knot values."""
    import jax.numpy as jnp
    s_n, s_t = 1.25, 0.9
    specs = [ParameterSpec.of("CN_scale", truth_system), ParameterSpec.of("CT_scale",
                                                                           truth_system)]
    scaled, _ = apply_physical(truth_system, specs, jnp.log(jnp.asarray([s_n, s_t])))
    config = personnel_config("flat_circular", Cmq=-0.08)
    config["added_mass"].update(mu11=0.2, mu33=0.4)
    table = {"alpha_deg": [float(a) for a in np.asarray(truth_system.aero_alpha_deg)],
             "CN": [s_n * float(c) for c in np.asarray(truth_system.aero_CN)],
             "CT": [s_t * float(c) for c in np.asarray(truth_system.aero_CT)]}
    config["canopy"]["aero"] = table
    reference = pj.load_system(config)
    rng = np.random.default_rng(3)
    base = np.asarray(pj.initial_state(truth_system, 30.0))
    for _ in range(6):
        y = base.copy()
        y[0:3] += rng.normal(scale=2.0, size=3)
        y[3:6] = rng.normal(scale=0.3, size=3)
        y[6:10] += rng.normal(scale=0.2, size=4)
        got = np.asarray(vector_field(0.0, jnp.asarray(y), scaled))
        want = np.asarray(vector_field(0.0, jnp.asarray(y), reference))
        unscaled = np.asarray(vector_field(0.0, jnp.asarray(y), truth_system))
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
        assert not np.allclose(got[:6], unscaled[:6], rtol=1e-3)
    # The descent speed scales as 1/sqrt(CT_scale).
    assert float(pj.descent_speed(scaled)) == pytest.approx(
        float(pj.descent_speed(truth_system)) / math.sqrt(s_t), rel=1e-12)
    # A table scale moves the system exactly where scale_table puts it.
    assert np.allclose(scale_table(truth_system, "CN_scale", s_n).aero_CN, scaled.aero_CN)
