"""`paradyn demo --quick` end to end: every promised file, the paper's trends reported."""

import json

import h5py

from paradyn_jax.cli import main


def test_demo_quick_writes_what_it_promises(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    text = capsys.readouterr().out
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
