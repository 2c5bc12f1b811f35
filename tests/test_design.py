"""Which drop to fly next (fit.design): the expected information of a candidate drop is the
one a fit of such a drop reports, information adds up with duration, a release without
disturbance carries almost none, and the command line ranks and refuses in one line."""

import json

import numpy as np
import pytest

from paradyn_jax.presets import personnel_config

import fit
from fit.design import Candidate, candidate_grid, design, drop_information

CONFIG = personnel_config("flat_circular", Cmq=-0.08)
ESTIMATE = {"mu11": 0.2, "mu33": 0.4}
SHORT = dict(t1=8.0, rate=25.0)


@pytest.fixture(scope="module")
def ranking():
    cands = candidate_grid(theta0_deg=(2.0, 30.0, 60.0), phi0_deg=(0.0,), **SHORT)
    return design(CONFIG, ESTIMATE, std={"mu11": 0.05, "mu33": 0.1}, candidates=cands)


def test_expected_sigma_is_what_a_fit_of_that_drop_reports():
    # An uninformative prior: the expected standard deviations are those of the drop alone.
    cand = Candidate(30.0, 0.0, (0.0, 0.0, 0.0), **SHORT)
    res = design(CONFIG, ESTIMATE, std={"mu11": 1e3, "mu33": 1e3}, candidates=[cand])
    drop = fit.synthesize(CONFIG, theta0_deg=30.0, signals=cand.signals, seed=5,
                          include_initial_state=False, **SHORT)
    opts = fit.FitOptions(scan=False, horizons=(SHORT["t1"],))
    result = fit.identify([drop], ["mu11", "mu33"], guess=ESTIMATE, options=opts)
    got = result.std
    for name in ESTIMATE:
        # The fit's sigma is scaled by its reduced chi2 (~1 with the right noise) and taken
        # at its optimum, not at the truth: agreement to ~20 %.
        assert got[name] == pytest.approx(res.best["std"][name], rel=0.2), name


def test_information_adds_up_with_duration():
    short = drop_information(CONFIG, ESTIMATE, list(ESTIMATE),
                             Candidate(30.0, t1=4.0, rate=25.0))
    long = drop_information(CONFIG, ESTIMATE, list(ESTIMATE),
                            Candidate(30.0, t1=8.0, rate=25.0))
    # The longer record contains the shorter: its information is larger in every direction.
    assert np.all(np.linalg.eigvalsh(long - short) > -1e-9 * np.abs(long).max())


def test_a_release_with_no_disturbance_ranks_last(ranking):
    labels = [r["label"] for r in ranking.ranked]
    assert labels[-1].startswith("pitch 2 deg")
    assert ranking.ranked[0]["det_ratio"] < 1e-2 * ranking.ranked[-1]["det_ratio"]
    for r in ranking.ranked:  # a drop never makes the estimate worse
        for name in ESTIMATE:
            assert r["std"][name] <= ranking.prior_std[name] * (1 + 1e-12)


def test_command_line(tmp_path, capsys):
    from fit.cli import main

    cfg = tmp_path / "system.json"
    cfg.write_text(json.dumps(CONFIG))
    fitted = tmp_path / "fit.json"
    fitted.write_text(json.dumps({"parameters": {"mu11": {"value": 0.2, "std": 0.02},
                                                 "mu33": {"value": 0.4, "std": 0.04}},
                                  "correlation": [[1.0, -0.5], [-0.5, 1.0]]}))
    out = tmp_path / "design.json"
    assert main(["design", str(cfg), "--from-fit", str(fitted), "--theta0", "5,40",
                 "--phi0", "0", "--t1", "4", "--rate", "25", "--json", str(out)]) == 0
    ranked = json.loads(out.read_text())["ranked"]
    assert [r["candidate"]["theta0_deg"] for r in ranked] == [40.0, 5.0]
    assert "rank  candidate" in capsys.readouterr().out
    assert main(["design", str(cfg), "--estimate", "mu11=0.2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "std" in err
    assert main(["design", str(cfg), "--from-fit", str(cfg)]) == 2
    assert "not a paradyn-fit --json result" in capsys.readouterr().err
