"""examples/identify_logged_drop.py runs, in its quick form, as a user runs it: logger CSV
files, import, fit and report, in a subprocess; the outputs are written and the estimate
recovers the values the flight was simulated with."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np

from fit.droptest import read_droptest

EXAMPLE = pathlib.Path(__file__).parent.parent / "examples" / "identify_logged_drop.py"
SIMULATED = {"mu11": 0.31, "mu33": 0.47}           # what the quick flight was simulated with


def test_logged_drop_example_runs_and_recovers_the_added_mass(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, PARADYN_EXAMPLE_QUICK="1", PARADYN_EXAMPLE_OUT=str(out),
               MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(EXAMPLE)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("logger/LOG.csv", "logger/GPS.csv", "logger/mapping.toml", "drop.h5",
                 "imported_signals.png", "fit.png", "fit.json", "report.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drop = read_droptest(out / "drop.h5")
    assert drop.format_version == 2 and drop.source == "measured"
    assert abs(drop.duration - 10.0) < 1e-9 and abs(drop.signal_rate("pos_ned") - 5.0) < 1e-9
    record = json.loads((out / "fit.json").read_text())
    for name, true in SIMULATED.items():
        est = record["parameters"][name]
        assert np.isfinite(est["std"]) and 0 < est["std"] < 0.02, est
        assert abs(est["value"] - true) < 4 * est["std"] + 0.005, (name, est)
    assert "| mu11 |" in (out / "report.md").read_text()
