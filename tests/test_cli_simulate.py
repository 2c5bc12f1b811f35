"""`paradyn simulate`: HDF5 and CSV output, one-line errors, no half-written files."""

import json

import h5py
import numpy as np
import pytest

import paradyn_jax as pj
from paradyn_jax.cli import main
from paradyn_jax.presets import personnel_config


@pytest.fixture(scope="module")
def config_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "system.json"
    path.write_text(json.dumps(personnel_config("aeroconical", Cmq=-0.05)))
    return path


def test_simulate_writes_hdf5(config_path, tmp_path):
    out = tmp_path / "traj.h5"
    assert main(["simulate", str(config_path), "--theta0", "20", "--t1", "3", "--out", str(out)]) == 0
    with h5py.File(out, "r") as f:
        t = f["time"][...]
        state = f["state"][...]
        assert t.shape == (301,) and state.shape == (301, 13)
        assert json.loads(f.attrs["config"])["canopy"]["aero"] == "aeroconical"
        np.testing.assert_allclose(f["theta"][0], np.deg2rad(20.0), atol=1e-12)
        np.testing.assert_allclose(f["tilt"][0], np.deg2rad(20.0), atol=1e-12)
    system = pj.load_system(config_path)
    direct = pj.simulate(system, pj.initial_state(system, 20.0), t)
    np.testing.assert_allclose(state, direct.ys, atol=1e-9)
    assert [p.name for p in tmp_path.iterdir()] == ["traj.h5"]  # no temporary left behind


def test_simulate_writes_csv(config_path, tmp_path):
    out = tmp_path / "traj.csv"
    assert main(["simulate", str(config_path), "--t1", "1", "--out", str(out)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[:2] == ["t", "u"] and header[-1] == "tilt" and len(header) == 18
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (101, 18)
    np.testing.assert_allclose(table[0, 15], np.deg2rad(30.0), atol=1e-12)


@pytest.mark.parametrize("args, message", [
    (["--out", "x.txt"], "must end in .h5 or .csv"),
    (["--t1", "-1", "--out", "x.h5"], "--t1 and --dt must be > 0"),
    (["--t1", "nan", "--out", "x.h5"], "--t1: must be finite"),
])
def test_bad_arguments(config_path, tmp_path, capsys, args, message, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", str(config_path)] + args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_bad_config_is_one_line(tmp_path, capsys):
    cfg = personnel_config()
    cfg["added_mass"]["mu33"] = "0.4x"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(cfg))
    assert main(["simulate", str(path), "--out", str(tmp_path / "o.h5")]) == 2
    err = capsys.readouterr().err
    assert 'bad.json: added_mass.mu33: must be a finite number, got "0.4x"' in err
    assert not (tmp_path / "o.h5").exists()


def test_failed_solve_writes_nothing(config_path, tmp_path, capsys):
    out = tmp_path / "o.h5"
    # Far too few steps allowed: the solver stops and the command refuses to write.
    assert main(["simulate", str(config_path), "--t1", "5", "--rtol", "1e-14", "--atol", "1e-16",
                 "--max-steps", "10", "--out", str(out)]) == 2
    assert "max_steps_reached" in capsys.readouterr().err
    assert not out.exists()
