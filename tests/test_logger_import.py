"""Flight-logger CSV import (docs/logger-import.md): units and the WGS-84 conversion against
independent answers, merged time bases, refusals that name the file and the column, and the
round trip of a synthetic drop written as logger files into the same fit as its HDF5.
"""

import csv
import json
import math

import numpy as np
import pytest

import paradyn_jax as pj
from fit import cli
from fit.droptest import read_droptest
from fit.identify import identify
from fit.logger import (STANDARD_GRAVITY, LoggerImportError, geodetic_to_ned, import_logger,
                        ned_to_geodetic)
from fit.options import FitOptions
from fit.synth import synthesize

DEG = math.pi / 180.0
ORIGIN_DEG = (47.25, 8.5, 420.0)      # the NED origin of the logged GPS: deg, deg, m


def _write_csv(path, header, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return str(path)


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "system.json"
    path.write_text(json.dumps(pj.to_config(pj.personnel("flat_circular"))))
    return str(path)


# -- units, the GPS conversion and the merged time base -----------------------------------

def _small_log(tmp_path, n=12):
    """A 100 Hz IMU log in ms, deg/s and g, and a 20 Hz GPS on its own clock (offset 3 ms)."""
    log = _write_csv(tmp_path / "log.csv", ["t_ms", "gx", "gy", "gz", "ax", "ay", "az"],
                     [[10 * k, 180.0, -90.0, 0.0, 0.0, 0.5, -1.0] for k in range(n)])
    gps = _write_csv(tmp_path / "gps.csv", ["t_ms", "lat", "lon", "alt"],
                     [[50 * k + 3, ORIGIN_DEG[0] + 1e-4 * k, ORIGIN_DEG[1] + 2e-4 * k,
                       ORIGIN_DEG[2] - 5.0 * k] for k in range(3)])
    return log, gps


MAPPING = {"time": {"column": "t_ms", "units": "ms"},
           "gyro": {"columns": ["gx", "gy", "gz"], "units": "deg/s"},
           "accel": {"columns": ["ax", "ay", "az"], "units": "g",
                     "sensor_position": [0.0, 0.0, 8.0]},
           "gps": {"latitude": "lat", "longitude": "lon", "altitude": "alt",
                   "time_units": "ms", "time": "t_ms"}}


def test_units_and_merged_time_bases(tmp_path, config_file):
    log, gps = _small_log(tmp_path)
    drop = import_logger(log, gps, mapping=MAPPING, config=config_file)
    # 12 IMU stamps (0..110 ms) and 3 GPS stamps (3, 53, 103 ms) that fall between them.
    expected_t = np.sort(np.r_[np.arange(12) * 0.01, 0.003, 0.053, 0.103])
    np.testing.assert_allclose(drop.time, expected_t, atol=1e-15)
    gyro, accel = drop.signals["gyro"].values, drop.signals["accel"].values
    imu_rows = np.isin(np.round(drop.time * 1000), np.arange(12) * 10)
    np.testing.assert_allclose(gyro[imu_rows], [[math.pi, -math.pi / 2, 0.0]] * 12, rtol=1e-15)
    np.testing.assert_allclose(accel[imu_rows], [[0.0, 0.5 * STANDARD_GRAVITY,
                                                  -STANDARD_GRAVITY]] * 12, rtol=1e-15)
    assert np.all(np.isnan(gyro[~imu_rows])) and np.all(np.isnan(accel[~imu_rows]))
    np.testing.assert_array_equal(drop.signals["accel"].sensor_position, [0.0, 0.0, 8.0])
    pos = drop.signals["pos_ned"].values
    fixes = np.isfinite(pos[:, 0])
    np.testing.assert_allclose(drop.time[fixes], [0.003, 0.053, 0.103], atol=1e-15)
    # The origin is the first fix; small offsets against the WGS-84 radii of curvature:
    # north = M dlat, east = N cos(lat) dlon, down = -dalt (M meridian, N prime vertical).
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    s = math.sin(ORIGIN_DEG[0] * DEG)
    M = a * (1 - e2) / (1 - e2 * s * s) ** 1.5 + ORIGIN_DEG[2]
    N = a / math.sqrt(1 - e2 * s * s) + ORIGIN_DEG[2]
    k = np.arange(3)
    np.testing.assert_array_equal(pos[fixes][0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(pos[fixes][:, 0], M * 1e-4 * DEG * k, rtol=2e-4)
    np.testing.assert_allclose(pos[fixes][:, 1], N * math.cos(ORIGIN_DEG[0] * DEG)
                               * 2e-4 * DEG * k, rtol=2e-4)
    np.testing.assert_allclose(pos[fixes][:, 2], 5.0 * k, atol=0.01)
    assert drop.format_version == 2 and drop.source == "measured"
    assert drop.initial_state is None and drop.truth is None


def test_geodetic_conversion_round_trips_and_is_the_tangent_plane():
    origin = (ORIGIN_DEG[0] * DEG, ORIGIN_DEG[1] * DEG, ORIGIN_DEG[2])
    ned = np.array([[0.0, 0.0, 0.0], [1500.0, -800.0, 30.0], [-2.0, 3.0, -1200.0]])
    lat, lon, alt = ned_to_geodetic(ned, origin)
    np.testing.assert_allclose(geodetic_to_ned(lat, lon, alt, origin), ned, atol=1e-8)
    # A point straight above the origin is straight "up" (-down), with no horizontal offset.
    up = geodetic_to_ned(np.array([origin[0]]), np.array([origin[1]]),
                         np.array([origin[2] + 100.0]), origin)
    np.testing.assert_allclose(up, [[0.0, 0.0, -100.0]], atol=1e-8)


def test_mapping_file_toml_and_json_and_the_command_line(tmp_path, config_file, capsys):
    log, gps = _small_log(tmp_path)
    toml = tmp_path / "map.toml"
    toml.write_text('title = "drop 7"\n[time]\ncolumn = "t_ms"\nunits = "ms"\n'
                    '[gyro]\ncolumns = ["gx", "gy", "gz"]\nunits = "deg/s"\nsigma = 0.1\n'
                    '[accel]\ncolumns = ["ax", "ay", "az"]\nunits = "g"\n'
                    'sensor_position = [0.0, 0.0, 8.0]\n'
                    '[gps]\nlatitude = "lat"\nlongitude = "lon"\naltitude = "alt"\n'
                    f'origin = [{ORIGIN_DEG[0]}, {ORIGIN_DEG[1]}, {ORIGIN_DEG[2]}]\n')
    mapping_json = tmp_path / "map.json"
    mapping_json.write_text(json.dumps(MAPPING))
    a = import_logger(log, gps, mapping=str(toml), config=config_file)
    b = import_logger(log, gps, mapping=str(mapping_json), config=config_file)
    assert a.title == "drop 7" and a.signals["gyro"].sigma == pytest.approx(0.1 * DEG)
    np.testing.assert_allclose(a.signals["gyro"].values, b.signals["gyro"].values, rtol=0)
    out = tmp_path / "drop.h5"
    rc = cli.main(["import", log, gps, "--out", str(out), "--config", config_file,
                   "--mapping", str(toml), "--gyro-units", "rad/s", "--title", "cli"])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    c = read_droptest(out)
    assert c.title == "cli" and c.format_version == 2
    # --gyro-units overrides the file's deg/s: the same numbers, now read as rad/s.
    np.testing.assert_allclose(c.signals["gyro"].values, a.signals["gyro"].values / DEG,
                               rtol=1e-15)
    np.testing.assert_allclose(c.signals["pos_ned"].values, a.signals["pos_ned"].values,
                               rtol=0, atol=0)
    # The options alone, without a mapping file; GPS columns in the LOG file itself.
    both = _write_csv(tmp_path / "both.csv", ["t", "gx", "gy", "gz", "n", "e", "d"],
                      [[0.1 * k, 0.01, 0.02, 0.03] + ([k, 2 * k, -k] if k % 4 == 0 else
                                                       ["", "", ""]) for k in range(12)])
    out2 = tmp_path / "both.h5"
    rc = cli.main(["import", both, "--out", str(out2), "--config", config_file, "--time", "t",
                   "--gyro", "gx,gy,gz", "--gyro-units", "rad/s", "--ned", "n,e,d"])
    d = read_droptest(out2)
    assert rc == 0 and d.n_samples == 12
    assert np.isfinite(d.signals["pos_ned"].values[:, 0]).sum() == 3
    np.testing.assert_array_equal(d.signals["pos_ned"].values[8], [8.0, 16.0, -8.0])


def test_time_offset_crop_and_logger_clock(tmp_path, config_file):
    """gps.time_offset moves the GPS stamps onto the LOG clock (here onto LOG stamps, so no
    row of its own), record.start/end cut the record, zero_time = false keeps the clock."""
    log, gps = _small_log(tmp_path, n=20)
    mapping = json.loads(json.dumps(MAPPING))
    mapping["gps"]["time_offset"] = -0.003
    mapping["record"] = {"start": 0.02, "end": 0.15, "zero_time": False}
    drop = import_logger(log, gps, mapping=mapping, config=config_file)
    np.testing.assert_allclose(drop.time, np.arange(2, 16) * 0.01, atol=1e-15)
    fixes = np.isfinite(drop.signals["pos_ned"].values[:, 0])
    np.testing.assert_allclose(drop.time[fixes], [0.05, 0.10], atol=1e-15)
    assert np.all(np.isfinite(drop.signals["gyro"].values))


# -- refusals -----------------------------------------------------------------------------

def _rows(n=12):
    return [[10 * k, 1.0, 2.0, 3.0, 0.0, 0.0, -1.0] for k in range(n)]


HEADER = ["t_ms", "gx", "gy", "gz", "ax", "ay", "az"]
IMU_ONLY = {k: MAPPING[k] for k in ("time", "gyro", "accel")}


@pytest.mark.parametrize("change, message", [
    (lambda h, r: (["t_ms", "gx", "gy", "GZ", "ax", "ay", "az"], r),
     "column 'gz': missing (the file has: t_ms, gx, gy, GZ"),
    (lambda h, r: (h, r[:4] + [[40, 1.0, "1.2.3", 3.0, 0.0, 0.0, -1.0]] + r[5:]),
     "column 'gy', row 5 (line 6): not a number: '1.2.3'"),
    (lambda h, r: (h, r[:6] + [[50, 1.0, 2.0, 3.0, 0.0, 0.0, -1.0]] + r[7:]),
     "column 't_ms', row 7 (line 8): time not strictly increasing (50 after 50)"),
    (lambda h, r: (h, r[:3] + [[30, 1.0, 2.0, 3.0, "nan", 0.0, -1.0]] + r[4:]),
     "column 'ax', row 4 (line 5): non-finite value 'nan'"),
    (lambda h, r: (h, r[:3] + [[30, 1.0, 2.0, 3.0, 0.0, "-inf", -1.0]] + r[4:]),
     "column 'ay', row 4 (line 5): non-finite value '-inf'"),
    (lambda h, r: (h, r[:2] + [[20, 1.0, "", 3.0, 0.0, 0.0, -1.0]] + r[3:]),
     "column 'gy', row 3 (line 4): empty while 'gx' has a value"),
    (lambda h, r: (h, []), "has a header but no data rows"),
    (lambda h, r: (h, r[:5]), "5 samples; a drop test needs at least 10"),
])
def test_refusals_name_the_file_the_column_and_what_is_wrong(tmp_path, config_file, change,
                                                             message):
    header, rows = change(HEADER, _rows())
    log = _write_csv(tmp_path / "log.csv", header, rows)
    out = tmp_path / "drop.h5"
    with pytest.raises(LoggerImportError) as info:
        import_logger(log, mapping=IMU_ONLY, config=config_file, out=str(out))
    text = str(info.value)
    assert text.startswith(log + ": ") and message in text and "\n" not in text, text
    assert not out.exists()                      # nothing written, not even in part


def test_refusals_of_the_mapping_and_of_empty_files(tmp_path, config_file, capsys):
    log = _write_csv(tmp_path / "log.csv", HEADER, _rows())
    bad_unit = json.loads(json.dumps(IMU_ONLY))
    bad_unit["gyro"]["units"] = "rpm"
    with pytest.raises(LoggerImportError, match=r"mapping: gyro.units: unknown unit 'rpm' "
                                                r"\(known: rad/s, deg/s\)"):
        import_logger(log, mapping=bad_unit, config=config_file)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(LoggerImportError, match="empty.csv: empty file"):
        import_logger(str(empty), mapping=IMU_ONLY, config=config_file)
    gps = _write_csv(tmp_path / "gps.csv", ["t_ms", "lat", "lon", "alt"],
                     [[0, 91.0, 8.0, 400.0]])
    with pytest.raises(LoggerImportError, match="gps.csv: a GPS file was given, but mapping "
                                                "maps no GPS column"):
        import_logger(log, gps, mapping=IMU_ONLY, config=config_file)
    with pytest.raises(LoggerImportError, match=r"gps.csv: column 'lat', row 1 \(line 2\): "
                                                r"latitude out of range \(91.0 deg\)"):
        import_logger(log, gps, mapping={**IMU_ONLY, "gps": MAPPING["gps"]},
                      config=config_file)
    with pytest.raises(LoggerImportError, match="accel.sensor_position: missing"):
        import_logger(log, mapping={**IMU_ONLY, "accel": {"columns": ["ax", "ay", "az"],
                                                          "units": "g"}}, config=config_file)
    # The command line: one line on stderr naming the file and column, exit status 2.
    out = tmp_path / "drop.h5"
    rc = cli.main(["import", log, "--out", str(out), "--config", config_file, "--time", "t_ms",
                   "--time-units", "ms", "--accel", "ax,ay,az", "--accel-units", "furlong",
                   "--sensor-position", "0,0,8"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and not out.exists()
    assert "accel.units: unknown unit 'furlong'" in err, err


# -- the round trip -----------------------------------------------------------------------

TRUTH = {"mu11": 0.31, "mu33": 0.47}
SIGNALS = ("pos_ned", "vel_ned", "gyro", "accel")


def _num(x) -> str:
    """A number as a logger writes it at full precision; an empty cell for no sample."""
    return "" if math.isnan(x) else repr(float(x))


def write_logger_files(drop, folder):
    """The drop as a logger writes it: LOG.csv at the record's rate (ms, deg/s, g) and
    GPS.csv at the fixes only (ms, lat/lon in deg, altitude in m, NED velocity); the mapping
    that reads them back, sigmas in the files' units."""
    ms = np.rint(drop.time * 1000).astype(int)
    gyro = drop.signals["gyro"].values / DEG
    accel = drop.signals["accel"].values / STANDARD_GRAVITY
    log = _write_csv(folder / "LOG.csv", HEADER,
                     [[t, *map(_num, g), *map(_num, a)] for t, g, a in zip(ms, gyro, accel)])
    pos, vel = drop.signals["pos_ned"].values, drop.signals["vel_ned"].values
    fix = np.isfinite(pos[:, 0])
    origin = (ORIGIN_DEG[0] * DEG, ORIGIN_DEG[1] * DEG, ORIGIN_DEG[2])
    lat, lon, alt = ned_to_geodetic(pos[fix], origin)
    gps = _write_csv(folder / "GPS.csv", ["time_ms", "lat_deg", "lon_deg", "alt_m", "vn", "ve",
                                          "vd"],
                     [[t, _num(a / DEG), _num(o / DEG), _num(h), *map(_num, v)]
                      for t, a, o, h, v in zip(ms[fix], lat, lon, alt, vel[fix])])
    sig = {k: drop.signals[k].sigma for k in SIGNALS}
    mapping = {"time": {"column": "t_ms", "units": "ms"},
               "gyro": {"columns": ["gx", "gy", "gz"], "units": "deg/s",
                        "sigma": sig["gyro"] / DEG},
               "accel": {"columns": ["ax", "ay", "az"], "units": "g",
                         "sigma": sig["accel"] / STANDARD_GRAVITY,
                         "sensor_position": list(drop.signals["accel"].sensor_position)},
               "gps": {"time": "time_ms", "time_units": "ms", "latitude": "lat_deg",
                       "longitude": "lon_deg", "altitude": "alt_m", "origin": list(ORIGIN_DEG),
                       "position_sigma": sig["pos_ned"], "velocity": ["vn", "ve", "vd"],
                       "velocity_sigma": sig["vel_ned"]}}
    return log, gps, mapping


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    """A 10 s synthetic drop (20 Hz IMU, 5 Hz GPS, no initial state) as HDF5 and as logger
    files imported back; the fit of mu11, mu33 to each."""
    folder = tmp_path_factory.mktemp("logger")
    drop = synthesize(pj.personnel("flat_circular", **TRUTH), t1=10.0, rate=20.0,
                      gps_rate=5.0, signals=SIGNALS, include_initial_state=False,
                      nominal={"mu11": 0.2, "mu33": 0.4}, theta0_deg=30.0, phi0_deg=10.0,
                      omega_B=(0.05, -0.1, 0.1), seed=3)
    h5 = folder / "drop.h5"
    from fit.droptest import write_droptest
    write_droptest(h5, drop)
    config = folder / "system.json"
    config.write_text(json.dumps(drop.config))
    log, gps, mapping = write_logger_files(drop, folder)
    imported = import_logger(log, gps, mapping=mapping, config=str(config),
                             out=str(folder / "imported.h5"))
    options = FitOptions(scan=False, starts=1, yaw_starts=1)
    fits = [identify([read_droptest(p)], ["mu11", "mu33"], options=options, progress=False)
            for p in (h5, folder / "imported.h5")]
    return drop, imported, fits


def test_imported_signals_equal_the_original_to_rounding(round_trip):
    drop, imported, _ = round_trip
    np.testing.assert_allclose(imported.time, drop.time, rtol=0, atol=1e-12)
    assert set(imported.signals) == set(drop.signals)
    for name, sig in drop.signals.items():
        got = imported.signals[name]
        np.testing.assert_array_equal(np.isnan(got.values), np.isnan(sig.values))
        scale = np.nanmax(np.abs(sig.values))
        np.testing.assert_allclose(got.values, sig.values, rtol=1e-12, atol=1e-9 * scale,
                                   err_msg=name)
        np.testing.assert_allclose(np.asarray(got.sigma), np.asarray(sig.sigma), rtol=1e-12)
    np.testing.assert_allclose(imported.signals["accel"].sensor_position,
                               drop.signals["accel"].sensor_position, rtol=0)
    assert imported.signal_rate("pos_ned") == pytest.approx(5.0)


def test_imported_file_fits_to_the_same_estimate_as_its_hdf5(round_trip):
    _, _, (fit_h5, fit_csv) = round_trip
    for name in TRUTH:
        assert fit_csv.values[name] == pytest.approx(fit_h5.values[name], rel=1e-7, abs=1e-9)
        assert fit_csv.std[name] == pytest.approx(fit_h5.std[name], rel=1e-5)
        # and the fit itself recovers the truth
        assert abs(fit_h5.values[name] - TRUTH[name]) < 4 * fit_h5.std[name] + 0.01
    assert fit_csv.reduced_chi2 == pytest.approx(fit_h5.reduced_chi2, rel=1e-6)
