"""`paradyn demo --quick` end to end: every promised file, the paper's trends reported, and a
report an engineer can read (Table 1 verdicts against the shipped table, every mode of the
baseline, one damping symbol, no "-0", the map's flags against the sweep's cycle counts)."""

import json
import re

import h5py
import numpy as np
import pytest

from paradyn_jax import report as rp
from paradyn_jax.cli import main
from paradyn_jax.cli.stability import load_table1


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--quick", "--out", str(out)])
    return rc, out, buf.getvalue()


def _table(report: str, header_start: str) -> list[list[str]]:
    """The cells of the Markdown table whose header line starts with ``header_start``."""
    lines = report.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[i + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def test_demo_quick_writes_what_it_promises(demo):
    rc, out, text = demo
    assert rc == 0
    for name in ("report.md", "summary.json", "table1.json", "table1.txt", "sweep.h5",
                 "sweep.png", "stability.json"):
        assert (out / name).is_file(), name
    figures = sorted(p.name for p in (out / "table1").iterdir())
    assert "table1.png" in figures and len(figures) == 12
    rows = json.loads((out / "table1.json").read_text())
    assert [r["case"] for r in rows] == list(range(1, 12))
    assert {"Tory/Ayres", "Present"} <= {r["model"] for r in rows}
    with h5py.File(out / "sweep.h5", "r") as f:
        assert f["done"][...].all() and f["damping_ratio"].shape == (81,)
    summary = json.loads((out / "summary.json").read_text())
    assert all(c["pass"] for c in summary["sweep"]["checks"])  # the paper's four trends
    report = (out / "report.md").read_text()
    assert "![sweep heatmaps](sweep.png)" in report and "table1/table1.png" in report
    assert "PASS" in text and "Pendulum mode" in text


def test_table1_verdicts_are_the_assessed_classes_against_the_paper(demo):
    _, out, text = demo
    report = (out / "report.md").read_text()
    assessed = {r["case"]: r["class"] for r in json.loads((out / "table1.json").read_text())}
    printed = {c["case"]: c["printed"]["class"] for c in load_table1()["cases"]}
    cells = _table(report, "| case |")
    assert [int(c[0]) for c in cells] == list(range(1, 12))
    for c in cells:
        case = int(c[0])
        assert c[6] == assessed[case]
        assert c[-1] == ("yes" if assessed[case] == printed[case] else "no"), case
    agree = sum(assessed[k] == printed[k] for k in printed)
    assert 0 < agree < 11  # the representative tables do not reproduce every class
    assert f"**{agree} of 11 classes match the paper.**" in report
    assert f"Table 1: {agree} of 11 classes match the paper" in text
    # The amplitude ranges named are those of the limit cycles each side.
    here = [r["amplitude_deg"] for r in json.loads((out / "table1.json").read_text())
            if r["class"] == "limit_cycle"]
    paper = [c["printed"]["amplitude_deg"] for c in load_table1()["cases"]
             if c["printed"]["class"] == "limit_cycle"]
    assert (f"{min(here):.1f}-{max(here):.1f} deg here" in report
            and f"{min(paper):.0f}-{max(paper):.0f} deg in the paper" in report)


def test_report_has_no_negative_zero_and_one_damping_symbol(demo):
    _, out, _ = demo
    report = (out / "report.md").read_text()
    for number in re.findall(r"[-−]\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", report):
        assert float(number.replace("−", "-")) != 0.0, number
    assert "ζ" in report
    assert "ξ" not in report and not re.search(r"\bxi\b", report, re.IGNORECASE)
    assert "zeta" not in report.lower()  # one spelling too: the symbol


def test_stability_section_lists_every_mode_with_the_unstable_lateral_pair(demo):
    _, out, _ = demo
    report = (out / "report.md").read_text()
    modes = json.loads((out / "stability.json").read_text())["modes"]
    cells = _table(report, "| mode |")
    assert len(cells) == len(modes)
    unstable = [m for m in modes if m["stable"] is False]
    assert any(m["plane"] == "lateral" and m["eigenvalue"][1] > 0 for m in unstable)
    marked = [c for c in cells if c[3] == "**no**"]
    assert len(marked) == len(unstable)
    for c, m in zip(marked, unstable):
        assert c[1] == m["plane"] and float(c[2].split()[0]) == pytest.approx(
            m["eigenvalue"][0], abs=1e-4)
    sens = _table(report, "| parameter | value | unit |")
    units = {row[0].split()[0]: row[2] for row in sens}
    assert units["z_cp,"] == "m" and units["store_mass"] == "kg"
    assert "normalised" in report and "∂ ln ζ / ∂ ln p" in report


def test_map_flags_are_the_cases_with_too_few_cycles(demo):
    _, out, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    flags = summary["sweep"]["flags"]
    with h5py.File(out / "sweep.h5", "r") as f:
        cycles = f["cycles"][...]
        damping = f["damping_ratio"][...]
    expected = np.flatnonzero(np.isfinite(damping) & (cycles < flags["min_cycles"]))
    assert flags["few_cycles"] == expected.tolist()
    assert flags["min_cycles"] == rp.MIN_CYCLES
    assert not set(flags["few_cycles"]) & set(flags["isolated"])
    # The trend checks count only the cases the map shows.
    assert all(c["cases"] >= 2 for c in summary["sweep"]["checks"])
