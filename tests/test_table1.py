"""The paper's Table 1 procedure: the shipped table, ``paradyn table1`` and ``paradyn assess``,
and the paper's qualitative findings (docs/model.md section 9)."""

import contextlib
import io
import json

import pytest

import paradyn_jax as pj
from paradyn_jax.cli import main
from paradyn_jax.cli.stability import load_table1, table1_system
from paradyn_jax.presets import personnel_config

# (case, canopy, model, mu11, mu33, l_p, printed damping ratio, period s, amplitude deg) as
# printed in the paper's Table 1; None where it prints words.
PRINTED = [
    (1, "aeroconical", "Tory/Ayres", 0.50, 0.80, 0.00, 0.15, 4.7, 0.0),
    (2, "aeroconical", "Present", 0.50, 0.80, 0.00, 0.00, 4.4, 35.0),
    (3, "aeroconical", "Tory/Ayres", 0.00, 0.80, 0.00, 0.19, 4.6, 0.0),
    (4, "aeroconical", "Present", 0.00, 0.80, 0.00, None, None, 0.0),
    (5, "flat_circular", "Tory/Ayres", 0.35, 0.60, 0.00, 0.03, 5.9, 0.0),
    (6, "flat_circular", "Present", 0.35, 0.60, 0.00, None, None, None),
    (7, "flat_circular", "Present", 0.35, 0.00, 0.00, None, None, 0.0),
    (8, "flat_circular", "Present", 0.35, 0.60, -0.08, 0.00, 4.9, 83.0),
    (9, "flat_circular", "Present", 0.35, 0.50, -0.08, 0.07, 6.1, 0.0),
    (10, "flat_circular", "Present", 0.00, 0.50, -0.08, 0.00, 3.2, 44.0),
    (11, "flat_circular", "Present", 0.15, 0.50, -0.08, 0.00, 4.0, 58.0),
]
ASSESS_KEYS = {"class", "damping_ratio", "period_s", "amplitude_deg", "cycles",
               "descent_speed", "final_alpha_deg"}            # docs/interface.md


@pytest.fixture(scope="module")
def table1_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("table1")
    out, plots = tmp / "table1.json", tmp / "plots"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["table1", "--json", str(out), "--plots", str(plots)])
    return rc, json.loads(out.read_text()), plots, buf.getvalue()


def test_shipped_table_is_the_printed_table():
    table = load_table1()
    assert table["mu55"] == 0.01 and table["mu15"] == 0.0
    assert len(table["cases"]) == 11
    for case, row in zip(table["cases"], PRINTED):
        n, canopy, model, mu11, mu33, lp, xi, T, amp = row
        assert (case["case"], case["canopy"], case["model"]) == (n, canopy, model)
        assert (case["mu11"], case["mu33"], case["l_p"]) == (mu11, mu33, lp)
        assert case["formulation"] == ("tory_ayres" if model == "Tory/Ayres" else "kirchhoff")
        p = case["printed"]
        assert (p["damping_ratio"], p["period_s"], p["amplitude_deg"]) == (xi, T, amp)
        assert p["class"] in pj.CLASSES
    by_case = {c["case"]: c["printed"]["class"] for c in table["cases"]}
    assert by_case[4] == "critically_damped" and by_case[6] == "divergent"
    assert by_case[7] == "steady_glide" and by_case[2] == "limit_cycle"


def test_table1_command(table1_run):
    rc, rows, plots, text = table1_run
    assert rc == 0
    assert [r["case"] for r in rows] == list(range(1, 12))
    for r, printed in zip(rows, PRINTED):
        assert ASSESS_KEYS <= set(r)
        assert r["class"] in pj.CLASSES
        assert (r["mu11"], r["mu33"], r["l_p"]) == printed[3:6]
        assert r["paper"]["damping_ratio"] == printed[6]
    names = sorted(p.name for p in plots.iterdir())
    assert names == [f"case{i:02d}.png" for i in range(1, 12)] + ["table1.png"]
    assert all((plots / n).stat().st_size > 5000 for n in names)
    assert "paper" in text and "Strong divergence" in text


def test_table1_rows_are_the_assess_command(table1_run, tmp_path, capsys):
    """``paradyn assess`` on case 9's configuration gives case 9's row."""
    _, rows, _, _ = table1_run
    case = load_table1()["cases"][8]
    cfg = tmp_path / "case9.json"
    cfg.write_text(json.dumps(pj.to_config(table1_system(case))))
    out = tmp_path / "case9-assess.json"
    assert main(["assess", str(cfg), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert ASSESS_KEYS <= set(result)
    for key in ASSESS_KEYS - {"class"}:
        assert result[key] == pytest.approx(rows[8][key], rel=1e-12), key
    assert result["class"] == rows[8]["class"] == "convergent"
    assert "convergent" in capsys.readouterr().out


def test_qualitative_agreement_with_the_paper(table1_run):
    _, rows, _, _ = table1_run
    cls = {r["case"]: r["class"] for r in rows}
    # convergent where the paper converges, a limit cycle where it finds one with l_p = -0.08
    for n in (1, 3, 5, 9):
        assert cls[n] == "convergent", n
    for n in (8, 10, 11):
        assert cls[n] == "limit_cycle", n
    # case 6: the present model does not settle with Tory and Ayres' baseline added mass
    assert cls[6] in ("limit_cycle", "divergent")
    # flat circular glides: a non-zero final angle of attack where the motion settles
    for n in (5, 7, 9):
        assert rows[n - 1]["final_alpha_deg"] > 10.0
    # aeroconical: back to vertical descent
    for n in (1, 2, 3, 4):
        assert rows[n - 1]["final_alpha_deg"] < 1e-3


def test_tory_ayres_is_more_damped_than_kirchhoff(table1_run):
    """The paper: Tory-Ayres predicts more damping than the present model at the same ratios
    (cases 1-2, aeroconical; 5-6, flat circular)."""
    _, rows, _, _ = table1_run
    xi = {r["case"]: r["damping_ratio"] for r in rows}
    assert xi[1] > xi[2]
    assert xi[5] > xi[6] + 0.1


def _mean_damping_and_period(mu11, mu33):
    r = pj.assess(pj.personnel("flat_circular", mu11=mu11, mu33=mu33, Cmq=-0.08))
    assert r["class"] in ("convergent", "limit_cycle"), (mu11, mu33, r["class"])
    return r["damping_ratio"], r["period_s"]


@pytest.mark.slow
def test_paper_trends_in_mu11_and_mu33():
    """Flat circular, Kirchhoff, l_p = -0.08, about mu11 = 0.2, mu33 = 0.4: damping and period
    increase with A11 (mu11 in [0, 0.5]) and decrease with A33 (mu33 in [0, 1])."""
    by_mu11 = [_mean_damping_and_period(a, 0.4) for a in (0.0, 0.2, 0.5)]
    by_mu33 = [_mean_damping_and_period(0.2, b) for b in (0.0, 0.4, 1.0)]
    xi, T = zip(*by_mu11)
    assert xi[0] < xi[1] < xi[2] and T[0] < T[1] < T[2]
    xi, T = zip(*by_mu33)
    assert xi[0] > xi[1] > xi[2] and T[0] > T[1] > T[2]


@pytest.mark.parametrize("argv, message", [
    (["--theta0", "nan"], "--theta0"),
    (["--theta0", "95"], "--theta0"),
    (["--t1", "-1"], "--t1"),
    (["--json", "/nonexistent/dir/a.json"], "does not exist"),
])
def test_assess_command_refuses_bad_input(tmp_path, capsys, argv, message):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps(personnel_config("aeroconical")))
    assert main(["assess", str(cfg), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_assess_and_table1_commands_refuse_missing_files(tmp_path, capsys):
    assert main(["assess", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["table1", "--plots", str(blocker)]) == 2
    assert "not a folder" in capsys.readouterr().err
