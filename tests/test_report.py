"""The report layer (paradyn_jax.report) and the fit figures' headings (fit.plots) on small
synthetic inputs whose answers are known: number formats, Table 1 verdicts, the map's flags
(too few cycles, isolated spikes against smooth slopes) and noise-only signals."""

import math

import numpy as np
import pytest

from fit import plots
from paradyn_jax import report as rp
from paradyn_jax.assessment import CLASSES


@pytest.mark.parametrize("x, spec, want", [
    (-0.0, ".3g", "0"), (-0.0001, ".2f", "0.00"), (-0.0004, "+.3f", "0.000"),
    (-1e-12, ".1e", "-1.0e-12"), (-1.25, ".1f", "-1.2"), (0.5, "+.2f", "+0.50"),
    (None, ".3g", "-"), (math.nan, ".3g", "-"), (math.inf, ".2f", "-"), (3, "d", "3"),
])
def test_fmt_never_writes_a_negative_zero(x, spec, want):
    assert rp.fmt(x, spec) == want


def _row(case, here, paper, amp=None, paper_amp=None):
    return {"case": case, "canopy": "flat_circular", "model": "Present", "mu11": 0.2,
            "mu33": 0.4, "l_p": -0.0, "class": here, "damping_ratio": -0.0, "period_s": 5.0,
            "amplitude_deg": amp, "final_alpha_deg": -0.01,
            "paper": {"class": paper, "text": "words", "amplitude_deg": paper_amp}}


def test_table1_markdown_verdicts_and_count():
    rows = [_row(1, "convergent", "convergent"), _row(2, "limit_cycle", "divergent", 18.4),
            _row(3, "limit_cycle", "limit_cycle", 9.7, 83.0),
            _row(4, "convergent", "limit_cycle", None, 35.0)]
    lines = rp.table1_markdown(rows)
    verdicts = [line.rstrip(" |").rsplit("|", 1)[1].strip() for line in lines[2:6]]
    assert verdicts == ["yes", "no", "yes", "no"]
    assert "**2 of 4 classes match the paper.**" in "\n".join(lines)
    assert "-0" not in "\n".join(lines)
    assert rp.amplitude_ranges(rows) == {"here": (9.7, 18.4, [2, 3]),
                                         "paper": (35.0, 83.0, [3, 4])}
    text = "\n".join(rp.amplitude_explanation(rows))
    assert "9.7-18.4 deg here" in text and "35-83 deg in the paper" in text


def _grid(n0=7, n1=6):
    x, y = np.meshgrid(np.linspace(0, 0.5, n0), np.linspace(0, 1, n1), indexing="ij")
    # A steep, smooth slope: its second differences vanish, so nothing on it is a spike.
    z = 0.3 + 0.8 * x - 0.5 * y
    T = 5.0 + 3.0 * x - 2.0 * y
    res = {"mu11": x.ravel(), "mu33": y.ravel(), "damping_ratio": z.ravel().copy(),
           "period_s": T.ravel().copy(), "cycles": np.full(n0 * n1, 5),
           "class": np.array(["convergent"] * (n0 * n1)), "done": np.ones(n0 * n1, bool),
           "amplitude_deg": np.zeros(n0 * n1)}
    return res, (n0, n1)


def test_map_flags_few_cycles_are_exactly_the_cases_below_the_count():
    res, shape = _grid()
    res["cycles"][[3, 10, 20]] = [1, 0, rp.MIN_CYCLES]
    res["damping_ratio"][10] = np.nan  # no resolved cycle: nothing to hide
    flags = rp.map_flags(res, shape)
    assert np.flatnonzero(flags["few_cycles"]).tolist() == [3]
    assert not flags["isolated"].any()  # a slope is not a spike
    assert np.array_equal(flags["shown"], np.isfinite(res["damping_ratio"])
                          & (res["cycles"] >= rp.MIN_CYCLES))


def test_map_flags_isolated_spikes_but_not_steps_between_classes():
    res, shape = _grid()
    k = np.ravel_multi_index((3, 2), shape)
    res["damping_ratio"][k] += 0.12            # the cell at 0.40 beside neighbours at 0.28
    j = np.ravel_multi_index((4, 4), shape)
    res["period_s"][j] += 1.0                  # a period 1 s above its neighbours
    small = np.ravel_multi_index((1, 1), shape)
    res["period_s"][small] += 0.4 * rp.ISOLATED_TOLERANCE["period_s"]   # within tolerance
    # A class boundary across the grid: the jump of the metric between classes is not a
    # spike (the last two rows are limit cycles at a damping ratio near 0).
    lc = np.ravel_multi_index(np.meshgrid([5, 6], range(shape[1]), indexing="ij"),
                              shape).ravel()
    res["class"][lc] = "limit_cycle"
    res["damping_ratio"][lc] = 0.004
    flags = rp.map_flags(res, shape)
    assert sorted(np.flatnonzero(flags["isolated"]).tolist()) == sorted([k, j])
    assert not flags["shown"][k] and not flags["shown"][j]


def test_sweep_map_axes_are_added_mass_ratios_with_cmq_shown():
    res, shape = _grid()
    res["cycles"][4] = 1
    flags = rp.map_flags(res, shape)
    fig = rp.plot_sweep_map(res, "mu11", "mu33", shape, CLASSES, flags, -0.08, "flat")
    try:
        axes = [ax for ax in fig.axes if ax.get_title()]
        assert {ax.get_xlabel() for ax in axes} == {r"$\mu_{11} = A_{11}/m$"}
        assert {ax.get_ylabel() for ax in axes} == {r"$\mu_{33} = A_{33}/m$"}
        assert "Cmq = -0.08" in fig._suptitle.get_text()
        titles = " ".join(ax.get_title() for ax in axes)
        assert "ζ" in titles and "xi" not in titles
        hatched = [p for p in axes[0].patches if p.get_hatch() == "//"]
        assert len(hatched) == 1  # one case with too few cycles
    finally:
        import matplotlib.pyplot as plt
        plt.close(fig)


def test_noise_only_signals_are_named_so_instead_of_a_fit_percent():
    rng = np.random.default_rng(1)
    sigma = 0.005
    flat = np.zeros(500)                               # a truth of ~0: the model says 0
    moving = 0.3 * np.sin(np.linspace(0, 20, 500))     # 60 sigma of content
    assert plots.noise_only(flat + 0.5 * sigma, sigma)
    assert not plots.noise_only(moving, sigma)
    three = np.stack([flat, flat, moving], axis=1)     # one column with content is enough
    assert not plots.noise_only(three, [sigma] * 3)
    assert plots.noise_only(np.stack([flat] * 3, axis=1), [sigma] * 3)
    head = plots.signal_heading("phi", flat, sigma, -0.0001)
    assert "noise only" in head and "%" not in head
    assert plots.signal_heading("theta", moving, sigma, -0.04) == "theta: fit 0.0 %"
    assert plots.signal_heading("theta", moving, sigma, 95.25) == "theta: fit 95.2 %"
    noise = rng.normal(scale=sigma, size=(20000, 2))
    assert plots.residual_sigmas(noise, [sigma, 2 * sigma]) == pytest.approx([1.0, 0.5],
                                                                             rel=0.03)


def test_bifurcation_section_names_every_hopf_point_and_the_coexistence():
    from paradyn_jax.cli.demo import _bifurcation_md

    points = [{"value": 0.335, "omega_rad_s": 0.95, "period_s": 6.6, "mode": "lateral",
               "plane": "lateral", "unstable_side": "above", "crossing_speed": 1.4,
               "alpha_deg": 13.8},
              {"value": 0.786, "omega_rad_s": 1.81, "period_s": 3.47, "mode": "pendulum",
               "plane": "longitudinal", "unstable_side": "above", "crossing_speed": 12.1,
               "alpha_deg": 10.2}]
    s = {"quick": False, "bifurcation": {"name": "mu33", "lo": 0.0, "hi": 1.0,
                                         "points": points, "limit_cycle_from": 0.375}}
    text = "\n".join(_bifurcation_md(s))
    rows = [line for line in text.splitlines() if line.startswith("| 0.")]
    assert [r.split("|")[1].strip() for r in rows] == ["0.3350", "0.7860"]
    assert "coexist" in text and "0.375" in text
    assert "coexist" not in "\n".join(_bifurcation_md(
        {"quick": False, "bifurcation": dict(s["bifurcation"], limit_cycle_from=0.9)}))
    assert "Not computed in --quick" in "\n".join(_bifurcation_md({"quick": True}))
    # With the release's cycle branch: the figure, the fold table and the exact range.
    fold = {"value": 0.4594, "amplitude_deg": 14.40, "period_s": 6.07, "branch": "release"}
    full = dict(s["bifurcation"], release_cycle=0.6, theta0_deg=30.0, cycle_folds=[fold],
                figure="bifurcation.png", data="bifurcation.json")
    text = "\n".join(_bifurcation_md({"quick": False, "bifurcation": full}))
    assert "![bifurcation diagram](bifurcation.png)" in text and "bifurcation.json" in text
    assert "| 0.4594 | 14.40 | 6.07 | the release's cycle |" in text
    assert ("Between the fold of cycles at μ33 0.4594 and the pendulum Hopf point at 0.7860"
            in text) and "lateral Hopf point at 0.3350" in text
    # The sweep's onset is named the same edge only within a few grid steps of the fold.
    assert "grid's view" not in text
    near = dict(full, limit_cycle_from=0.475)
    assert "grid's view" in "\n".join(_bifurcation_md({"quick": False, "bifurcation": near}))


def _diagram():
    return {"cycles": [
        {"from_hopf": 0.786, "points": [], "folds": [
            {"value": 0.528, "amplitude_deg": 7.99, "period_s": 6.26, "x0": [0.0]}]},
        {"from_release": 0.6, "theta0_deg": 30.0, "points": [], "folds": [
            {"value": np.float64(0.4594), "amplitude_deg": 14.4, "period_s": 6.07}]}]}


def test_cycle_folds_are_every_branch_s_folds_in_increasing_value():
    folds = rp.cycle_folds(_diagram())
    assert [(f["value"], f["branch"]) for f in folds] == [(0.4594, "release"), (0.528, "hopf")]
    assert all(type(f["value"]) is float and "x0" not in f for f in folds)
    assert rp.cycle_folds({"cycles": []}) == [] and rp.cycle_folds({}) == []
    lines = rp.cycle_folds_markdown(folds, "mu33")
    assert lines[0].startswith("| fold of cycles, μ33 |") and len(lines) == 4
    assert lines[3] == "| 0.5280 | 7.99 | 6.26 | born at a Hopf point |"


def test_coexistence_runs_from_the_release_fold_to_the_subcritical_hopf_point_above():
    folds = rp.cycle_folds(_diagram())
    lateral = {"value": 0.335, "plane": "lateral", "unstable_side": "above"}
    pendulum = {"value": 0.786, "plane": "longitudinal", "unstable_side": "above"}
    assert rp.coexistence([lateral, pendulum], folds) == (0.4594, 0.786)
    # A fold of a Hopf-born branch, a fold above the Hopf point, or a Hopf point whose
    # trim is unstable below is no edge of coexistence.
    assert rp.coexistence([lateral, pendulum], [f for f in folds if f["branch"] == "hopf"]) \
        is None
    assert rp.coexistence([dict(pendulum, value=0.4)], folds) is None
    assert rp.coexistence([dict(pendulum, unstable_side="below")], folds) is None
    assert rp.coexistence([lateral], folds) is None


def test_trend_checks_read_the_slopes_through_the_baseline():
    from paradyn_jax.report import trend_checks

    m11, m33 = np.meshgrid(np.linspace(0, 0.5, 5), np.linspace(0, 1, 6), indexing="ij")
    res = {"mu11": m11.ravel(), "mu33": m33.ravel(),
           "damping_ratio": (0.3 + m11 - 0.2 * m33).ravel(),
           "period_s": (5.0 + 2 * m11 - m33).ravel()}
    base = {"mu11": 0.25, "mu33": 0.4}
    checks = trend_checks(res, m11.shape, base)
    assert [c["pass"] for c in checks] == [True] * 4
    assert np.isclose(checks[0]["slope"], 1.0) and np.isclose(checks[1]["slope"], -0.2)
    res["period_s"] = (5.0 - 2 * m11 - m33).ravel()       # the period now falls with A11
    assert [c["pass"] for c in trend_checks(res, m11.shape, base)] == [True, True, False, True]
    hidden = np.ones(m11.size, bool)
    hidden[:] = False
    assert all(c["cases"] == 0 for c in trend_checks(res, m11.shape, base, hidden))
