"""Flight-logger data in: CSV files of an inertial unit and a GPS to a drop-test file
(docs/logger-import.md, docs/droptest.md format version 2).

A logger writes a CSV file with a time column and the gyro and accelerometer columns in its
own units, and often a GPS log beside it on its own time base. :func:`import_logger` reads
them through a column map (:class:`LoggerMapping`, from a JSON or TOML file or a dict),
converts to the format's units (rad/s, m/s^2, m, m/s, s), turns latitude, longitude and
altitude into local NED about an origin (WGS-84, :func:`geodetic_to_ned`), merges the time
bases onto one ``/time`` with NaN where a signal has no sample, and returns (and writes,
atomically, through :func:`fit.droptest.write_droptest`) a validated
:class:`fit.droptest.DropTest`.

Refusals are :class:`LoggerImportError`, one line naming the file, the column (or mapping
key) and what is wrong: a missing column, a non-numeric or non-finite value (with its row),
a time that does not increase, an unknown unit, an empty file.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import DropTestError

__all__ = ["LoggerMapping", "LoggerImportError", "import_logger", "read_mapping",
           "geodetic_to_ned", "ned_to_geodetic", "STANDARD_GRAVITY", "UNITS"]

#: Standard gravity, m/s^2: an accelerometer's "g" (ISO 80000-3), not the system's ``g``.
STANDARD_GRAVITY = 9.80665

_FT = 0.3048
#: Units a column may be in, by kind: name -> factor to the format's SI unit, except time:
#: name -> the number of its units in a second (a stamp is divided by it, exactly for whole
#: ms and us). Latitude and longitude convert to rad.
UNITS: Mapping[str, Mapping[str, float]] = {
    "time": {"s": 1.0, "ms": 1e3, "us": 1e6},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "acceleration": {"m/s^2": 1.0, "g": STANDARD_GRAVITY},
    "angle": {"deg": math.pi / 180.0, "rad": 1.0},
    "length": {"m": 1.0, "ft": _FT},
    "speed": {"m/s": 1.0, "ft/s": _FT},
}

# WGS-84 ellipsoid: semi-major axis (m) and first eccentricity squared.
_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


class LoggerImportError(DropTestError):
    """A logger file or column map that cannot be imported; the one-line message names the
    file (or mapping) and the column or key at fault."""


# -- WGS-84 and local NED ----------------------------------------------------------------

def _ecef(lat, lon, alt):
    """Earth-centred, Earth-fixed coordinates (m) of geodetic latitude and longitude (rad)
    and height above the WGS-84 ellipsoid (m)."""
    lat, lon, alt = (np.asarray(v, dtype=np.float64) for v in (lat, lon, alt))
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)   # prime-vertical radius
    return np.stack([(n + alt) * np.cos(lat) * np.cos(lon),
                     (n + alt) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - _WGS84_E2) + alt) * np.sin(lat)], axis=-1)


def _ned_axes(lat0, lon0) -> np.ndarray:
    """Rows: the north, east and down unit vectors at (lat0, lon0) (rad), ECEF axes."""
    sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    return np.array([[-sl * co, -sl * so, cl],
                     [-so, co, 0.0],
                     [-cl * co, -cl * so, -sl]])


def geodetic_to_ned(lat, lon, alt, origin) -> np.ndarray:
    """Local north-east-down position (m) of WGS-84 geodetic points about ``origin``.

    The NED frame is the tangent plane at the origin (x north, y east, z down along the
    ellipsoid normal there): ``p_NED = R (p_ECEF - p0_ECEF)``. The simulator's NED frame is
    flat (docs/model.md section 1); over a drop (a few km) the tangent plane and the curved
    surface part by ``d^2 / 2R``, 8 cm in height at 1 km.

    Args:
        lat, lon: geodetic latitude and longitude, rad, shape (N,).
        alt: height above the ellipsoid, m (up), shape (N,).
        origin: (lat0 rad, lon0 rad, alt0 m).

    Returns:
        float64 (N, 3), m: north, east, down.
    """
    lat0, lon0, alt0 = (float(v) for v in origin)
    d = _ecef(lat, lon, alt) - _ecef(lat0, lon0, alt0)
    return d @ _ned_axes(lat0, lon0).T


def ned_to_geodetic(ned, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inverse of :func:`geodetic_to_ned`: WGS-84 latitude, longitude (rad) and height
    (m) of local NED points (m, (N, 3)) about ``origin`` (lat0 rad, lon0 rad, alt0 m). The
    latitude is found by fixed-point iteration to 1e-15 rad."""
    lat0, lon0, alt0 = (float(v) for v in origin)
    p = _ecef(lat0, lon0, alt0) + np.asarray(ned, dtype=np.float64) @ _ned_axes(lat0, lon0)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lon = np.arctan2(y, x)
    r = np.hypot(x, y)
    lat = np.arctan2(z, r * (1.0 - _WGS84_E2))
    for _ in range(50):
        n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
        alt = r / np.cos(lat) - n
        new = np.arctan2(z, r * (1.0 - _WGS84_E2 * n / (n + alt)))
        done = np.max(np.abs(new - lat)) < 1e-15
        lat = new
        if done:
            break
    n = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * np.sin(lat) ** 2)
    return lat, lon, r / np.cos(lat) - n


# -- the column map ----------------------------------------------------------------------

def _unit(kind: str, value: Any, where: str) -> float:
    known = UNITS[kind]
    if not isinstance(value, str) or value not in known:
        raise LoggerImportError(f"{where}: unknown unit {value!r} (known: "
                                f"{', '.join(known)})")
    return known[value]


def _column(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise LoggerImportError(f"{where}: must be a column name, got {value!r}")
    return value.strip()


def _triad(value: Any, where: str) -> tuple[str, str, str]:
    if isinstance(value, str):
        value = [v for v in value.split(",")]
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise LoggerImportError(f"{where}: must be three column names (x, y, z), got "
                                f"{value!r}")
    return tuple(_column(v, where) for v in value)


def _numbers(value: Any, n: int | None, where: str, what: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or (n is None and arr.ndim != 0) or (n is not None and arr.shape != (n,)) \
            or not np.all(np.isfinite(arr)):
        raise LoggerImportError(f"{where}: must be {what}, got {value!r}")
    return arr


def _sigma(value: Any, where: str, factor: float):
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape not in ((), (3,)) or not np.all(np.isfinite(arr)) \
            or not np.all(arr > 0):
        raise LoggerImportError(f"{where}: must be a number > 0 or three of them, got "
                                f"{value!r}")
    arr = arr * factor
    return float(arr) if arr.ndim == 0 else arr


def _section(d: Mapping, key: str, where: str, known: Sequence[str]) -> dict | None:
    sec = d.get(key)
    if sec is None:
        return None
    if not isinstance(sec, Mapping):
        raise LoggerImportError(f"{where}: [{key}] must be a table of settings, got "
                                f"{type(sec).__name__}")
    for k in sec:
        if k not in known:
            raise LoggerImportError(f"{where}: {key}.{k}: unknown setting (known: "
                                    f"{', '.join(known)})")
    return dict(sec)


@dataclass(frozen=True)
class _Triad:
    """Three columns of one signal, the factor to SI and the per-axis signs."""

    columns: tuple[str, str, str]
    factor: float
    signs: np.ndarray
    sigma: float | np.ndarray | None = None


_IMU_KEYS = ("columns", "units", "signs", "sigma")
_GPS_KEYS = ("time", "time_units", "time_offset", "latitude", "longitude", "altitude",
             "angle_units", "altitude_units", "position", "position_units", "velocity",
             "velocity_units", "origin", "position_sigma", "velocity_sigma")
_TOP_KEYS = ("title", "delimiter", "time", "gyro", "accel", "gps", "record")


@dataclass(frozen=True)
class LoggerMapping:
    """How the columns of a logger's CSV files become the signals of a drop test (the
    mapping file of docs/logger-import.md, checked on construction by :meth:`from_dict`).

    Attributes:
        time: the LOG file's time column; ``time_factor``: its units per second (``s`` 1,
            ``ms`` 1000, ``us`` 10^6).
        gyro: body angular rates (p, q, r): columns, factor to rad/s (``rad/s``,
            ``deg/s``), signs per axis, 1-sigma noise in rad/s (or ``None``).
        accel: specific force, body axes: columns, factor to m/s^2 (``m/s^2``, ``g`` =
            :data:`STANDARD_GRAVITY`), signs, sigma in m/s^2.
        sensor_position: the accelerometer's position from O, body axes, m (3,).
        gps_time, gps_time_factor, gps_time_offset: the GPS time column (in the GPS file,
            or the LOG file when there is none; ``None``: the LOG's column name), its units
            per second (``None``: the LOG time's), and the offset (s) added to it to put it
            on the LOG clock.
        geodetic: (latitude, longitude, altitude) columns, or ``None``; ``angle_factor``
            (``deg``, ``rad``) and ``altitude_factor`` (``m``, ``ft``; height up).
        position: local (north, east, down) columns instead, factor ``m`` or ``ft``.
        velocity: GPS ground velocity (north, east, down) columns, or ``None``.
        origin: (lat rad, lon rad, alt m) of the NED origin, or ``None``: the first fix.
        start, end: keep only samples in ``[start, end]`` on the LOG clock, s (``None``:
            the whole record); ``zero_time``: shift ``/time`` to start at 0 (default).
        merge_tolerance: two time stamps closer than this (s) are one sample of ``/time``.
        delimiter: the CSV field separator (default ``,``).
        title: the drop's title.
        where: where the mapping came from, for messages.
    """

    time: str
    time_factor: float = 1.0
    gyro: _Triad | None = None
    accel: _Triad | None = None
    sensor_position: np.ndarray | None = None
    gps_time: str | None = None
    gps_time_factor: float | None = None
    gps_time_offset: float = 0.0
    geodetic: tuple[str, str, str] | None = None
    angle_factor: float = math.pi / 180.0
    altitude_factor: float = 1.0
    position: _Triad | None = None
    velocity: _Triad | None = None
    origin: tuple[float, float, float] | None = None
    position_sigma: float | np.ndarray | None = None
    start: float | None = None
    end: float | None = None
    zero_time: bool = True
    merge_tolerance: float = 1e-6
    delimiter: str = ","
    title: str = ""
    where: str = "mapping"

    @property
    def has_gps(self) -> bool:
        """Whether any GPS signal is mapped."""
        return self.geodetic is not None or self.position is not None \
            or self.velocity is not None

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "mapping") -> "LoggerMapping":
        """The mapping of a dict in the mapping-file layout (docs/logger-import.md).

        Raises:
            LoggerImportError: an unknown key or unit, a missing required key, a value of
                the wrong kind; the message starts with ``where``.
        """
        if not isinstance(d, Mapping):
            raise LoggerImportError(f"{where}: must be a table of settings, got "
                                    f"{type(d).__name__}")
        for k in d:
            if k not in _TOP_KEYS:
                raise LoggerImportError(f"{where}: {k}: unknown setting (known: "
                                        f"{', '.join(_TOP_KEYS)})")
        kw: dict[str, Any] = {"where": where}
        time = _section(d, "time", where, ("column", "units"))
        if time is None or "column" not in time:
            raise LoggerImportError(f"{where}: time.column: missing (the LOG file's time "
                                    f"column)")
        kw["time"] = _column(time["column"], f"{where}: time.column")
        kw["time_factor"] = _unit("time", time.get("units", "s"), f"{where}: time.units")

        for name, kind in (("gyro", "rate"), ("accel", "acceleration")):
            sec = _section(d, name, where, _IMU_KEYS + (("sensor_position",) if name ==
                                                        "accel" else ()))
            if sec is None:
                continue
            if "columns" not in sec:
                raise LoggerImportError(f"{where}: {name}.columns: missing")
            if "units" not in sec:
                raise LoggerImportError(f"{where}: {name}.units: missing (one of "
                                        f"{', '.join(UNITS[kind])})")
            factor = _unit(kind, sec["units"], f"{where}: {name}.units")
            kw[name] = _Triad(_triad(sec["columns"], f"{where}: {name}.columns"), factor,
                              _signs(sec.get("signs"), f"{where}: {name}.signs"),
                              _sigma(sec.get("sigma"), f"{where}: {name}.sigma", factor))
            if name == "accel":
                if "sensor_position" not in sec:
                    raise LoggerImportError(f"{where}: accel.sensor_position: missing (the "
                                            f"accelerometer's position from O, body axes, m)")
                kw["sensor_position"] = _numbers(sec["sensor_position"], 3,
                                                 f"{where}: accel.sensor_position",
                                                 "three finite numbers (m, body axes)")

        gps = _section(d, "gps", where, _GPS_KEYS)
        if gps is not None:
            _gps_settings(gps, where, kw)

        rec = _section(d, "record", where, ("start", "end", "zero_time", "merge_tolerance"))
        if rec is not None:
            for key in ("start", "end"):
                if rec.get(key) is not None:
                    kw[key] = float(_numbers(rec[key], None, f"{where}: record.{key}",
                                             "a finite number (s)"))
            if "zero_time" in rec:
                if not isinstance(rec["zero_time"], bool):
                    raise LoggerImportError(f"{where}: record.zero_time: must be true or "
                                            f"false, got {rec['zero_time']!r}")
                kw["zero_time"] = rec["zero_time"]
            if "merge_tolerance" in rec:
                tol = float(_numbers(rec["merge_tolerance"], None,
                                     f"{where}: record.merge_tolerance", "a number >= 0 (s)"))
                if tol < 0:
                    raise LoggerImportError(f"{where}: record.merge_tolerance: must be >= 0, "
                                            f"got {tol!r}")
                kw["merge_tolerance"] = tol
        if "title" in d:
            if not isinstance(d["title"], str):
                raise LoggerImportError(f"{where}: title: must be text, got {d['title']!r}")
            kw["title"] = d["title"]
        if "delimiter" in d:
            if not isinstance(d["delimiter"], str) or len(d["delimiter"]) != 1:
                raise LoggerImportError(f"{where}: delimiter: must be one character, got "
                                        f"{d['delimiter']!r}")
            kw["delimiter"] = d["delimiter"]
        mapping = cls(**kw)
        if mapping.gyro is None and mapping.accel is None and not mapping.has_gps:
            raise LoggerImportError(f"{where}: maps no signal (give gyro, accel or gps "
                                    f"columns)")
        return mapping


def _signs(value: Any, where: str) -> np.ndarray:
    if value is None:
        return np.ones(3)
    arr = _numbers(value, 3, where, "three signs, each 1 or -1")
    if not np.all(np.abs(arr) == 1.0):
        raise LoggerImportError(f"{where}: must be three signs, each 1 or -1, got {value!r}")
    return arr


def _gps_settings(gps: dict, where: str, kw: dict) -> None:
    """Fill ``kw`` with the [gps] table's settings."""
    w = f"{where}: gps"
    geo = [gps.get(k) for k in ("latitude", "longitude", "altitude")]
    if any(v is not None for v in geo):
        if any(v is None for v in geo):
            missing = [k for k, v in zip(("latitude", "longitude", "altitude"), geo)
                       if v is None]
            raise LoggerImportError(f"{w}.{missing[0]}: missing (latitude, longitude and "
                                    f"altitude go together)")
        if "position" in gps:
            raise LoggerImportError(f"{w}.position: give latitude/longitude/altitude or a "
                                    f"local NED position, not both")
        kw["geodetic"] = tuple(_column(v, f"{w}.{k}") for v, k in
                               zip(geo, ("latitude", "longitude", "altitude")))
        kw["angle_factor"] = _unit("angle", gps.get("angle_units", "deg"),
                                   f"{w}.angle_units")
        kw["altitude_factor"] = _unit("length", gps.get("altitude_units", "m"),
                                      f"{w}.altitude_units")
        if gps.get("origin") is not None:
            o = _numbers(gps["origin"], 3, f"{w}.origin",
                         "three finite numbers (latitude, longitude in angle_units; "
                         "altitude in altitude_units)")
            kw["origin"] = (o[0] * kw["angle_factor"], o[1] * kw["angle_factor"],
                            o[2] * kw["altitude_factor"])
    elif "position" in gps:
        factor = _unit("length", gps.get("position_units", "m"), f"{w}.position_units")
        kw["position"] = _Triad(_triad(gps["position"], f"{w}.position"), factor,
                                np.ones(3))
    if "position" in gps or kw.get("geodetic"):
        factor = (kw["position"].factor if "position" in kw else kw["altitude_factor"])
        kw["position_sigma"] = _sigma(gps.get("position_sigma"), f"{w}.position_sigma",
                                      factor)
    elif "origin" in gps or "position_sigma" in gps:
        key = "origin" if "origin" in gps else "position_sigma"
        raise LoggerImportError(f"{w}.{key}: no GPS position is mapped (latitude/longitude/"
                                f"altitude or position)")
    if gps.get("velocity") is not None:
        factor = _unit("speed", gps.get("velocity_units", "m/s"), f"{w}.velocity_units")
        kw["velocity"] = _Triad(_triad(gps["velocity"], f"{w}.velocity"), factor,
                                np.ones(3), _sigma(gps.get("velocity_sigma"),
                                                   f"{w}.velocity_sigma", factor))
    if kw.get("geodetic") is None and "position" not in kw and "velocity" not in kw:
        raise LoggerImportError(f"{w}: maps no GPS column (latitude/longitude/altitude, "
                                f"position or velocity)")
    if gps.get("time") is not None:
        kw["gps_time"] = _column(gps["time"], f"{w}.time")
    if "time_units" in gps:
        kw["gps_time_factor"] = _unit("time", gps["time_units"], f"{w}.time_units")
    if "time_offset" in gps:
        kw["gps_time_offset"] = float(_numbers(gps["time_offset"], None, f"{w}.time_offset",
                                               "a finite number (s)"))


def read_mapping(path: str | os.PathLike) -> dict:
    """The settings of a mapping file: JSON (``.json``) or TOML (any other name), as a dict
    for :meth:`LoggerMapping.from_dict`.

    Raises:
        LoggerImportError: the file cannot be read or parsed (the message names it).
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            data = f.read()
    except OSError as e:
        raise LoggerImportError(f"{name}: cannot read the mapping file "
                                f"({e.strerror or e})") from None
    try:
        if name.lower().endswith(".json"):
            return json.loads(data.decode("utf-8"))
        import tomllib
        return tomllib.loads(data.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        kind = "JSON" if name.lower().endswith(".json") else "TOML"
        raise LoggerImportError(f"{name}: not a valid {kind} mapping file "
                                f"({' '.join(str(e).split())})") from None


def _as_mapping(mapping) -> LoggerMapping:
    if isinstance(mapping, LoggerMapping):
        return mapping
    if isinstance(mapping, Mapping):
        return LoggerMapping.from_dict(mapping)
    if isinstance(mapping, (str, os.PathLike)):
        return LoggerMapping.from_dict(read_mapping(mapping), os.fspath(mapping))
    raise LoggerImportError(f"mapping: must be a LoggerMapping, a dict or a mapping file, "
                            f"got {type(mapping).__name__}")


# -- reading the CSV files ----------------------------------------------------------------

@dataclass
class _Table:
    """The header and the data rows of one CSV file, cells as text."""

    name: str
    header: list[str]
    rows: list[list[str]]
    lines: list[int]           # the file's line number of each row (1-based)
    index: dict[str, int] = field(default_factory=dict)

    def column_index(self, column: str) -> int:
        if column not in self.index:
            shown = ", ".join(self.header[:12]) + (", ..." if len(self.header) > 12 else "")
            raise LoggerImportError(f"{self.name}: column {column!r}: missing (the file has: "
                                    f"{shown})")
        return self.index[column]

    def where(self, column: str, k: int) -> str:
        return f"{self.name}: column {column!r}, row {k + 1} (line {self.lines[k]})"


def _read_table(path: str, delimiter: str) -> _Table:
    if not os.path.exists(path):
        raise LoggerImportError(f"{path}: no such file")
    if os.path.isdir(path):
        raise LoggerImportError(f"{path}: is a folder, not a CSV file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f, delimiter=delimiter)
            header, rows, lines = None, [], []
            for row in reader:
                if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue          # blank lines and comment lines
                if header is None:
                    header = [c.strip() for c in row]
                    continue
                rows.append(row)
                lines.append(reader.line_num)
    except UnicodeDecodeError:
        raise LoggerImportError(f"{path}: not a text (UTF-8) CSV file") from None
    except csv.Error as e:
        raise LoggerImportError(f"{path}: not a CSV file ({e})") from None
    except OSError as e:
        raise LoggerImportError(f"{path}: cannot read ({e.strerror or e})") from None
    if header is None:
        raise LoggerImportError(f"{path}: empty file (no header row)")
    if not rows:
        raise LoggerImportError(f"{path}: has a header but no data rows")
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in index:
            raise LoggerImportError(f"{path}: column {name!r}: appears twice in the header")
        index[name] = i
    for row, line in zip(rows, lines):
        if len(row) != len(header):
            raise LoggerImportError(f"{path}: line {line}: {len(row)} fields, the header has "
                                    f"{len(header)}")
    return _Table(path, header, rows, lines, index)


def _cell(table: _Table, column: str, k: int, text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise LoggerImportError(f"{table.where(column, k)}: not a number: "
                                f"{text.strip()!r}") from None
    if not math.isfinite(x):
        raise LoggerImportError(f"{table.where(column, k)}: non-finite value "
                                f"{text.strip()!r}")
    return x


def _time(table: _Table, column: str, per_second: float, offset: float = 0.0) -> np.ndarray:
    """A strictly increasing time column, s (stamps divided by ``per_second``, plus
    ``offset``)."""
    j = table.column_index(column)
    t = np.empty(len(table.rows))
    for k, row in enumerate(table.rows):
        if not row[j].strip():
            raise LoggerImportError(f"{table.where(column, k)}: empty time stamp")
        t[k] = _cell(table, column, k, row[j])
    steps = np.diff(t)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size:
        k = int(bad[0]) + 1
        raise LoggerImportError(f"{table.where(column, k)}: time not strictly increasing "
                                f"({table.rows[k][j].strip()} after "
                                f"{table.rows[k - 1][j].strip()})")
    return t / per_second + offset


def _columns(table: _Table, columns: Sequence[str], rows: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Columns as float64 (M, len(columns)) and the rows where they are all present. A row
    whose cells are all empty has no sample (NaN); some empty and some not is refused."""
    idx = [table.column_index(c) for c in columns]
    values = np.full((len(table.rows), len(columns)), np.nan)
    present = np.zeros(len(table.rows), dtype=bool)
    for k, row in enumerate(table.rows):
        cells = [row[j].strip() for j in idx]
        filled = [bool(c) for c in cells]
        if not any(filled):
            continue
        if not all(filled):
            empty = columns[filled.index(False)]
            given = columns[filled.index(True)]
            raise LoggerImportError(f"{table.where(empty, k)}: empty while {given!r} has a "
                                    f"value (a sample has all its columns or none)")
        values[k] = [_cell(table, c, k, text) for c, text in zip(columns, cells)]
        present[k] = True
    if not present.any():
        raise LoggerImportError(f"{table.name}: column {columns[0]!r}: has no sample (every "
                                f"cell empty)")
    return values, present


# -- the import ---------------------------------------------------------------------------

def _merge_times(times: Sequence[np.ndarray], tol: float, names: Sequence[str]
                 ) -> tuple[np.ndarray, list[np.ndarray]]:
    """One increasing time base from several: stamps closer than ``tol`` are one sample
    (the first file's stamp kept). Returns the merged times and, per input, the row of the
    merged base of each of its stamps."""
    stamps = np.concatenate(times)
    source = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)])
    order = np.lexsort((source, stamps))
    sorted_t = stamps[order]
    new = np.concatenate([[True], np.diff(sorted_t) > tol])
    cluster = np.cumsum(new) - 1
    merged = sorted_t[new]
    rows = np.empty(len(stamps), dtype=np.int64)
    rows[order] = cluster
    out, start = [], 0
    for i, t in enumerate(times):
        r = rows[start:start + len(t)]
        if np.any(np.diff(r) == 0):
            k = int(np.flatnonzero(np.diff(r) == 0)[0]) + 1
            raise LoggerImportError(f"{names[i]}: time stamps closer than the merge "
                                    f"tolerance ({tol:g} s) at row {k + 1}")
        out.append(r)
        start += len(t)
    return merged, out


def import_logger(log: str | os.PathLike, gps: str | os.PathLike | None = None, *,
                  mapping, config, out: str | os.PathLike | None = None,
                  title: str | None = None):
    """A drop test from a flight logger's CSV files (docs/logger-import.md).

    The LOG file holds the time column and the inertial unit's columns (and the GPS columns
    when there is no GPS file); the GPS file, when given, holds the GPS columns on its own
    time base. Each signal is converted to the format's units: gyro to rad/s, accelerometer
    to m/s^2 (``g`` is :data:`STANDARD_GRAVITY`), the GPS latitude, longitude and altitude
    (WGS-84) to local NED about ``mapping.origin`` or the first fix
    (:func:`geodetic_to_ned`), NED positions and velocities to m and m/s. The time bases are
    merged onto one ``/time`` (stamps within ``merge_tolerance`` are one sample) and every
    signal is NaN where it has no sample. A row whose cells of one signal are all empty has
    no sample of that signal.

    Args:
        log: the LOG CSV file (a header row, then one row per sample; ``#`` comment lines
            and blank lines are skipped).
        gps: the GPS CSV file, or ``None`` when the GPS columns are in the LOG file.
        mapping: a :class:`LoggerMapping`, a dict of the mapping-file layout, or the path of
            a mapping file (JSON or TOML).
        config: the system configuration (docs/model.md section 8): a dict or a JSON path;
            written to ``/system`` (its added mass the first guess of a fit).
        out: where to write the drop-test file (atomically; ``None``: not written).
        title: the drop's title (default the mapping's, else the LOG file's name).

    Returns:
        the :class:`fit.droptest.DropTest` (source ``"measured"``, no initial state, format
        version 2 when it has gyro or accel).

    Raises:
        LoggerImportError: one line naming the file and the column (or the mapping key): a
            missing column or file, an empty file, a non-numeric or non-finite value (with
            its row and line), a time that does not strictly increase, an unknown unit, a
            record of fewer than 10 samples, a configuration that fails validation.
    """
    from .droptest import DropTest, Signal, write_droptest

    m = _as_mapping(mapping)
    log_name = os.fspath(log)
    config = _load_config(config)
    log_table = _read_table(log_name, m.delimiter)
    t_log = _time(log_table, m.time, m.time_factor)
    times, names = [t_log], [log_name]
    signals: dict[str, tuple[int, np.ndarray, np.ndarray, Any]] = {}
    for name, triad in (("gyro", m.gyro), ("accel", m.accel)):
        if triad is not None:
            v, present = _columns(log_table, triad.columns)
            signals[name] = (0, v * triad.factor * triad.signs, present, triad.sigma)
    if gps is not None and not m.has_gps:
        raise LoggerImportError(f"{os.fspath(gps)}: a GPS file was given, but {m.where} maps "
                                f"no GPS column ([gps] latitude/longitude/altitude, position "
                                f"or velocity)")
    if m.has_gps:
        if gps is not None:
            gps_table = _read_table(os.fspath(gps), m.delimiter)
            gps_time = m.gps_time or m.time
            gps_factor = m.gps_time_factor if m.gps_time_factor is not None else m.time_factor
            times.append(_time(gps_table, gps_time, gps_factor, m.gps_time_offset))
            names.append(gps_table.name)
            src = 1
        else:
            if m.gps_time not in (None, m.time):
                raise LoggerImportError(f"{m.where}: gps.time: {m.gps_time!r} names a GPS "
                                        f"file's time column, but no GPS file was given")
            gps_table, src = log_table, 0
        if m.geodetic is not None:
            v, present = _columns(gps_table, m.geodetic)
            lat, lon = v[:, 0] * m.angle_factor, v[:, 1] * m.angle_factor
            alt = v[:, 2] * m.altitude_factor
            for what, col, x, limit in (("latitude", m.geodetic[0], lat, math.pi / 2),
                                        ("longitude", m.geodetic[1], lon, 2 * math.pi)):
                bad = np.flatnonzero(present & ~(np.abs(x) <= limit))
                if bad.size:
                    k = int(bad[0])
                    text = gps_table.rows[k][gps_table.index[col]].strip()
                    raise LoggerImportError(f"{gps_table.where(col, k)}: {what} out of range "
                                            f"({text} {_unit_name('angle', m.angle_factor)})")
            origin = m.origin
            if origin is None:
                k = int(np.flatnonzero(present)[0])
                origin = (lat[k], lon[k], alt[k])
            pos = np.full_like(v, np.nan)
            pos[present] = geodetic_to_ned(lat[present], lon[present], alt[present], origin)
            signals["pos_ned"] = (src, pos, present, m.position_sigma)
        elif m.position is not None:
            v, present = _columns(gps_table, m.position.columns)
            signals["pos_ned"] = (src, v * m.position.factor, present, m.position_sigma)
        if m.velocity is not None:
            v, present = _columns(gps_table, m.velocity.columns)
            signals["vel_ned"] = (src, v * m.velocity.factor, present, m.velocity.sigma)

    time, rows = _merge_times(times, m.merge_tolerance, names)
    keep = np.ones(len(time), dtype=bool)
    if m.start is not None:
        keep &= time >= m.start - m.merge_tolerance
    if m.end is not None:
        keep &= time <= m.end + m.merge_tolerance
    n = int(keep.sum())
    if n < 10:
        span = (f" in [{m.start if m.start is not None else '-inf'}, "
                f"{m.end if m.end is not None else 'inf'}] s" if m.start is not None
                or m.end is not None else "")
        raise LoggerImportError(f"{log_name}: {n} samples{span}; a drop test needs at least "
                                f"10")
    out_signals = {}
    for name, (src, values, present, sigma) in signals.items():
        full = np.full((len(time), 3), np.nan)
        full[rows[src][present]] = values[present]
        full = full[keep]
        if not np.isfinite(full).any():
            raise LoggerImportError(f"{names[src]}: {name}: no sample inside the record's "
                                    f"time span")
        out_signals[name] = Signal.of(name, full, sigma,
                                      m.sensor_position if name == "accel" else None)
    time = time[keep]
    if m.zero_time:
        time = time - time[0]
    title = title if title is not None else (m.title or os.path.basename(log_name))
    try:
        drop = DropTest(time=time, signals=out_signals, config=config, title=title,
                        source="measured")
    except DropTestError as e:
        raise LoggerImportError(f"{log_name}: {str(e).removeprefix('DropTest: ')}") from None
    if out is not None:
        write_droptest(out, drop)
    return drop


def _unit_name(kind: str, factor: float) -> str:
    return next(k for k, v in UNITS[kind].items() if v == factor)


def _load_config(config) -> dict:
    """The system configuration as a dict (a dict, or a JSON file), checked by
    :func:`paradyn_jax.load_system`."""
    import paradyn_jax as pj

    if isinstance(config, (str, os.PathLike)):
        name = os.fspath(config)
        try:
            with open(name, encoding="utf-8") as f:
                config = json.load(f)
        except OSError as e:
            raise LoggerImportError(f"{name}: cannot read the configuration "
                                    f"({e.strerror or e})") from None
        except ValueError as e:
            raise LoggerImportError(f"{name}: not a JSON configuration "
                                    f"({' '.join(str(e).split())})") from None
        where = name
    else:
        where = "config"
    if not isinstance(config, Mapping):
        raise LoggerImportError(f"{where}: a system configuration must be a JSON object")
    try:
        pj.load_system(dict(config))
    except pj.ParadynError as e:
        raise LoggerImportError(f"{where}: {' '.join(str(e).split())}") from None
    return json.loads(json.dumps(dict(config)))
