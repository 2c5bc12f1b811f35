"""Drop-test files: the HDF5 format of ``docs/droptest.md``, versions 1 and 2.

One file holds one drop::

    /                 attrs format = "paradyn-droptest", format_version = 1 or 2,
                            title, source ("measured" | "synthetic"), created (ISO 8601)
    /system           attrs config = JSON of the system (docs/model.md section 8)
    /time             float64 (N,), s; finite, strictly increasing, N >= 10
    /signals/<name>   float64 (N,) or (N, 3); attrs units (required), sigma (optional);
                      accel also sensor_position (3,), m, body axes, from O (required)
    /initial_state    optional float64 (13,): best-known state at time[0]
    /truth            optional (synthetic files only): attrs hold the true parameter values

Version 2 adds the inertial unit's signals ``gyro`` and ``accel``
(:data:`fit.signals.SIGNAL_SINCE_VERSION`); a file that carries one says version 2, any other
file is written as version 1, and a version-1 file reads as it always has. Signals sampled at
different rates share ``/time``, NaN where a signal has no sample.

In memory a drop is a :class:`DropTest`. :func:`read_droptest` opens a file read-only and
never modifies it; :func:`write_droptest` writes a temporary file beside the target and renames
it into place. Both refuse a drop that breaks the format with a :class:`DropTestError` whose
one-line message names the file and the dataset or attribute.

Units are SI, angles in rad; the known signals and their frames are listed in
:data:`fit.signals.KNOWN_SIGNALS`. A NaN sample is a sample that was not measured (never zero).
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .errors import DropTestError
from .signals import (DEFAULT_SIGMA, KNOWN_SIGNALS, POSITIONED_SIGNALS, columns_of,
                      format_version_of, units_of)

FORMAT = "paradyn-droptest"
#: The newest format version this module reads and writes.
FORMAT_VERSION = 2
#: The versions this reader knows.
KNOWN_VERSIONS = (1, 2)
SOURCES = ("measured", "synthetic")
MIN_SAMPLES = 10
STATE_SIZE = 13

__all__ = ["DropTest", "Signal", "ExtraSignal", "DropTestError", "read_droptest",
           "write_droptest", "FORMAT", "FORMAT_VERSION", "KNOWN_VERSIONS", "DEFAULT_SIGMA"]


class _Problem(Exception):
    """A format violation at ``where`` (a dataset or attribute); the caller adds the file."""

    def __init__(self, where: str, what: str):
        super().__init__(f"{where}: {what}")
        self.where, self.what = where, what


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def _show(value: Any) -> str:
    text = repr(value.item() if isinstance(value, np.generic) else value)
    return text if len(text) <= 60 else text[:57] + "..."


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _attr_value(value: Any) -> Any:
    """An HDF5 attribute value as plain Python: str, bool, int, float, or a NumPy array."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, np.generic):
        value = value.item()
        return value.decode("utf-8", errors="replace") if isinstance(value, bytes) else value
    if isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.array(value)
        if arr.dtype.kind not in "biufUS" and arr.dtype != object:
            raise TypeError(f"unsupported attribute array of dtype {arr.dtype}")
        if arr.dtype == object:
            arr = np.array([v.decode("utf-8", "replace") if isinstance(v, bytes) else v
                            for v in arr.ravel()]).reshape(arr.shape)
        return _readonly(arr)
    raise TypeError(f"unsupported attribute value {_show(value)} ({type(value).__name__})")


def _attrs_equal(a: Mapping, b: Mapping) -> bool:
    if set(a) != set(b):
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not _arrays_equal(np.asarray(x), np.asarray(y)):
                return False
        elif isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        elif x != y or type(x) is not type(y):
            return False
    return True


def _arrays_equal(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


@dataclass(frozen=True, eq=False)
class Signal:
    """One measured signal.

    Attributes:
        values: float64 (N,) or (N, 3) (read-only), in ``units``; NaN where not measured.
        units: the units string, which for a known name must be the one of
            :data:`fit.signals.KNOWN_SIGNALS` (``"rad"``, ``"rad/s"``, ``"m"``, ``"m/s"``,
            ``"m/s^2"``).
        sigma: 1-sigma measurement noise in ``units``: a float, a float64 (3,) array (one per
            column of a (N, 3) signal), or ``None`` when unknown.
        sensor_position: float64 (3,) (read-only), m, body axes, from O: where the sensor
            is. Required for the :data:`fit.signals.POSITIONED_SIGNALS` (``accel``), ``None``
            for every other signal.
    """

    values: np.ndarray
    units: str
    sigma: float | np.ndarray | None = None
    sensor_position: np.ndarray | None = None

    def __post_init__(self):
        try:
            values = np.array(self.values, dtype=np.float64)
        except (TypeError, ValueError):
            raise DropTestError(f"Signal: values must be real numbers, got "
                                f"{_show(self.values)}") from None
        object.__setattr__(self, "values", _readonly(values))
        if not isinstance(self.units, str):
            raise DropTestError(f"Signal: units must be a string, got {_show(self.units)}")
        sigma = self.sigma
        if sigma is not None:
            try:
                arr = np.array(sigma, dtype=np.float64)
            except (TypeError, ValueError):
                raise DropTestError(f"Signal: sigma must be a number or an array of numbers, "
                                    f"got {_show(sigma)}") from None
            sigma = float(arr) if arr.ndim == 0 else _readonly(arr)
        object.__setattr__(self, "sigma", sigma)
        r = self.sensor_position
        if r is not None:
            try:
                r = _readonly(np.array(r, dtype=np.float64))
            except (TypeError, ValueError):
                raise DropTestError(f"Signal: sensor_position must be 3 numbers (m, body "
                                    f"axes), got {_show(self.sensor_position)}") from None
        object.__setattr__(self, "sensor_position", r)

    @classmethod
    def of(cls, name: str, values, sigma=None, sensor_position=None) -> "Signal":
        """A known signal with its required units filled in (``Signal.of("theta", x, 0.005)``,
        ``Signal.of("accel", f, 0.05, sensor_position=(0, 0, 8.5))``)."""
        if name not in KNOWN_SIGNALS:
            raise DropTestError(f"Signal: unknown signal name {name!r} "
                                f"(known: {', '.join(KNOWN_SIGNALS)})")
        return cls(values, units_of(name), sigma, sensor_position)

    @property
    def nan_fraction(self) -> float:
        """Fraction of the entries that are NaN (not measured)."""
        return float(np.mean(np.isnan(self.values))) if self.values.size else 0.0

    def __eq__(self, other):
        if not isinstance(other, Signal):
            return NotImplemented
        if self.units != other.units or not _arrays_equal(self.values, other.values):
            return False
        if (self.sensor_position is None) != (other.sensor_position is None):
            return False
        if self.sensor_position is not None and not _arrays_equal(self.sensor_position,
                                                                   other.sensor_position):
            return False
        if self.sigma is None or other.sigma is None:
            return self.sigma is None and other.sigma is None
        return _arrays_equal(np.asarray(self.sigma), np.asarray(other.sigma))

    __hash__ = None


@dataclass(frozen=True, eq=False)
class ExtraSignal:
    """A dataset under ``/signals`` whose name this version does not know: carried through
    untouched (values, dtype and attributes) and never fitted.

    Attributes:
        values: the dataset's contents as read (``dataset[()]``).
        attrs: its attributes (plain Python values or NumPy arrays).
        dtype: the HDF5 dtype to write it back with (``None``: inferred from ``values``).
    """

    values: Any
    attrs: Mapping[str, Any] = field(default_factory=dict)
    dtype: Any = None

    def __post_init__(self):
        values = self.values
        if isinstance(values, np.ndarray):
            values = _readonly(values.copy())
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "attrs", dict(self.attrs))

    def __eq__(self, other):
        if not isinstance(other, ExtraSignal):
            return NotImplemented
        a, b = np.asarray(self.values), np.asarray(other.values)
        return _arrays_equal(a, b) and _attrs_equal(self.attrs, other.attrs)

    __hash__ = None


@dataclass(frozen=True, eq=False)
class DropTest:
    """One drop test (docs/droptest.md), checked on construction.

    Attributes:
        time: float64 (N,) sample times, s; finite, strictly increasing, N >= 10 (read-only).
        signals: name -> :class:`Signal` for the names of :data:`fit.signals.KNOWN_SIGNALS`
            (at least one; each with a finite sample); (N,) or (N, 3) to match ``time``.
        config: the system configuration (docs/model.md section 8) as a JSON-able dict; it
            validates with ``paradyn_jax.load_system``. Its ``added_mass`` block is the nominal
            value or the first guess, not the truth.
        initial_state: float64 (13,) best-known state at ``time[0]`` (docs/model.md layout:
            u, v, w air-relative velocity in body axes, m/s; p, q, r, rad/s; quaternion
            body -> NED; x_N, y_E, z_D, m), or ``None``.
        truth: the true parameter values of a synthetic drop (``mu11``, ``mu33``, ``Cmq``,
            ``initial_state``...), or ``None``. Kept apart on purpose: **a fitter never reads
            it**; only checks of a fit against the truth do.
        title: free text.
        source: ``"measured"`` or ``"synthetic"`` (default: ``"synthetic"`` when ``truth`` is
            given, else ``"measured"``). A measured drop carries no truth.
        created: ISO 8601 creation time (default: now, UTC).
        extra_signals: name -> :class:`ExtraSignal` for unknown names under ``/signals``.

    Equality (``==``) is exact, NaN equal to NaN.
    """

    time: np.ndarray
    signals: Mapping[str, Signal]
    config: Mapping[str, Any]
    initial_state: np.ndarray | None = None
    truth: Mapping[str, Any] | None = None
    title: str = ""
    source: str | None = None
    created: str | None = None
    extra_signals: Mapping[str, ExtraSignal] = field(default_factory=dict)

    def __post_init__(self):
        try:
            fields = _normalize(self)
        except _Problem as p:
            raise DropTestError(f"DropTest: {p}") from None
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    # -- derived quantities ---------------------------------------------------------------

    @property
    def n_samples(self) -> int:
        """N, the number of samples."""
        return int(self.time.shape[0])

    @property
    def duration(self) -> float:
        """``time[-1] - time[0]``, s."""
        return float(self.time[-1] - self.time[0])

    @property
    def rate(self) -> float:
        """Sample rate, Hz: 1 / the median sample interval."""
        return float(1.0 / np.median(np.diff(self.time)))

    @property
    def format_version(self) -> int:
        """The format version the file of this drop says: 2 when it carries a version-2
        signal (``gyro``, ``accel``), else 1 (:func:`fit.signals.format_version_of`)."""
        return max(format_version_of(name) for name in self.signals)

    def signal_rate(self, name: str) -> float:
        """The sample rate of one signal, Hz: 1 / the median interval between the times at
        which it has a finite sample (a GPS at 5 Hz in a 100 Hz record says 5); NaN when it
        has a single sample."""
        values = self.signals[name].values
        rows = np.isfinite(values) if values.ndim == 1 else np.isfinite(values).any(axis=1)
        t = self.time[rows]
        return float(1.0 / np.median(np.diff(t))) if t.size > 1 else math.nan

    def system(self, dtype=None):
        """The :class:`paradyn_jax.System` of :attr:`config` (its nominal added mass)."""
        import paradyn_jax as pj
        return pj.load_system(self.config, dtype=dtype)

    def replace(self, **changes) -> "DropTest":
        """A copy with some fields changed (checked again)."""
        return dataclasses.replace(self, **changes)

    def __eq__(self, other):
        if not isinstance(other, DropTest):
            return NotImplemented
        if not _arrays_equal(self.time, other.time):
            return False
        if set(self.signals) != set(other.signals) or any(
                self.signals[k] != other.signals[k] for k in self.signals):
            return False
        if (self.initial_state is None) != (other.initial_state is None):
            return False
        if self.initial_state is not None and not _arrays_equal(self.initial_state,
                                                                 other.initial_state):
            return False
        if (self.truth is None) != (other.truth is None):
            return False
        if self.truth is not None and not _attrs_equal(self.truth, other.truth):
            return False
        if set(self.extra_signals) != set(other.extra_signals) or any(
                self.extra_signals[k] != other.extra_signals[k] for k in self.extra_signals):
            return False
        return (self.config == other.config and self.title == other.title
                and self.source == other.source and self.created == other.created)

    __hash__ = None


# -- checks shared by the constructor and the reader -------------------------------------

def _where_signal(name: str) -> str:
    return f"dataset /signals/{name}"


def _check_time(time: Any, where: str = "dataset /time") -> np.ndarray:
    try:
        t = np.array(time, dtype=np.float64)
    except (TypeError, ValueError):
        raise _Problem(where, f"must hold real numbers, got {_show(time)}") from None
    if t.ndim != 1:
        raise _Problem(where, f"must be one-dimensional (N,), has shape {t.shape}")
    if t.shape[0] < MIN_SAMPLES:
        raise _Problem(where, f"has {t.shape[0]} samples, needs at least {MIN_SAMPLES}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise _Problem(where, f"must be finite, time[{bad[0]}] = {float(t[bad[0]])!r}")
    step = np.diff(t)
    bad = np.flatnonzero(~(step > 0))
    if bad.size:
        i = int(bad[0]) + 1
        raise _Problem(where, f"must be strictly increasing, time[{i}] = {float(t[i])!r} "
                              f"follows time[{i - 1}] = {float(t[i - 1])!r}")
    return _readonly(t)


def _check_signal(name: str, sig: Any, n: int) -> Signal:
    where = _where_signal(name)
    if not isinstance(sig, Signal):
        raise _Problem(where, f"must be a fit.droptest.Signal, got {type(sig).__name__}")
    ncol, units, _ = KNOWN_SIGNALS[name]
    values = sig.values
    shape = (n,) if ncol is None else (n, ncol)
    if values.shape != shape:
        want = "(N,)" if ncol is None else f"(N, {ncol})"
        raise _Problem(where, f"has shape {values.shape}, expected {want} = {shape} to match "
                              f"/time (N = {n})")
    if sig.units != units:
        raise _Problem(f"attribute 'units' of /signals/{name}",
                       f"must be {units!r}, got {sig.units!r}")
    if np.isinf(values).any():
        i = np.argwhere(np.isinf(values))[0]
        raise _Problem(where, f"has an infinite value at index {tuple(int(k) for k in i)} "
                              f"(a missing sample is NaN)")
    if not np.isfinite(values).any():
        raise _Problem(where, "has no finite sample (all NaN)")
    if sig.sigma is not None:
        swhere = f"attribute 'sigma' of /signals/{name}"
        s = np.asarray(sig.sigma, dtype=np.float64)
        if ncol is None and s.size != 1:
            raise _Problem(swhere, f"must be a scalar for a (N,) signal, has shape {s.shape}")
        if ncol is not None and s.shape not in ((), (1,), (ncol,)):
            raise _Problem(swhere, f"must be a scalar or one value per column ({ncol},), has "
                                   f"shape {s.shape}")
        if not (np.all(np.isfinite(s)) and np.all(s > 0)):
            raise _Problem(swhere, f"must be finite and > 0, got {_show(sig.sigma)}")
        if s.size == 1 and sig.sigma is not None and not isinstance(sig.sigma, float):
            sig = Signal(values, units, float(s.reshape(())), sig.sensor_position)
    rwhere = f"attribute 'sensor_position' of /signals/{name}"
    r = sig.sensor_position
    if name in POSITIONED_SIGNALS:
        if r is None:
            raise _Problem(rwhere, "missing required attribute (the sensor's position from O, "
                                   "m, body axes, shape (3,))")
        if r.shape != (3,):
            raise _Problem(rwhere, f"must have shape (3,) (m, body axes, from O), has shape "
                                   f"{r.shape}")
        if not np.all(np.isfinite(r)):
            raise _Problem(rwhere, f"must be finite, got {r.tolist()}")
    elif r is not None:
        raise _Problem(rwhere, f"only {', '.join(sorted(POSITIONED_SIGNALS))} carries a "
                               f"sensor position")
    return sig


def _check_config(config: Any, where: str = "attribute 'config' of /system") -> dict:
    import paradyn_jax as pj
    if not isinstance(config, Mapping):
        raise _Problem(where, f"must be a JSON object (a dict), got {type(config).__name__}")
    try:
        pj.load_system(config)
    except ValueError as e:
        raise _Problem(where, f"invalid system configuration: {_one_line(e)}") from None
    try:
        return json.loads(json.dumps(config, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise _Problem(where, f"is not JSON-serialisable: {_one_line(e)}") from None


def _check_initial_state(y0: Any, where: str = "dataset /initial_state") -> np.ndarray:
    try:
        y = np.array(y0, dtype=np.float64)
    except (TypeError, ValueError):
        raise _Problem(where, f"must hold real numbers, got {_show(y0)}") from None
    if y.shape != (STATE_SIZE,):
        raise _Problem(where, f"must have shape ({STATE_SIZE},), has shape {y.shape}")
    if not np.all(np.isfinite(y)):
        raise _Problem(where, f"must be finite, got {y.tolist()}")
    if not np.sum(y[6:10] ** 2) > 0:
        raise _Problem(where, "the quaternion (entries 6-9) is zero")
    return _readonly(y)


def _check_attrs(attrs: Any, where: str) -> dict:
    if not isinstance(attrs, Mapping):
        raise _Problem(where, f"must be a mapping of names to values, got "
                              f"{type(attrs).__name__}")
    out = {}
    for key, value in attrs.items():
        if not isinstance(key, str) or not key or "/" in key:
            raise _Problem(where, f"attribute name {key!r} is not a valid name")
        try:
            out[key] = _attr_value(value)
        except TypeError as e:
            raise _Problem(f"{where}, attribute {key!r}", _one_line(e)) from None
    return out


def _string(value: Any, where: str) -> str:
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if not isinstance(value, str):
        raise _Problem(where, f"must be a string, got {_show(value)}")
    return value


def _normalize(drop: DropTest) -> dict:
    """Check every field of ``drop``; return the normalised values (raises :class:`_Problem`)."""
    time = _check_time(drop.time)
    n = time.shape[0]
    if not isinstance(drop.signals, Mapping):
        raise _Problem("group /signals", "must be a mapping of names to Signal")
    extra = drop.extra_signals if drop.extra_signals is not None else {}
    if not isinstance(extra, Mapping):
        raise _Problem("group /signals", "extra_signals must be a mapping of names to "
                                         "ExtraSignal")
    signals: dict[str, Signal] = {}
    for name, sig in drop.signals.items():
        if name not in KNOWN_SIGNALS:
            raise _Problem(_where_signal(name), f"unknown signal name (known: "
                                                f"{', '.join(KNOWN_SIGNALS)}); carry other "
                                                f"data in extra_signals")
        signals[name] = _check_signal(name, sig, n)
    if not signals:
        raise _Problem("group /signals", f"has no known signal (this version knows "
                                         f"{', '.join(KNOWN_SIGNALS)})")
    signals = {k: signals[k] for k in KNOWN_SIGNALS if k in signals}   # the table's order
    extras: dict[str, ExtraSignal] = {}
    for name, sig in extra.items():
        where = _where_signal(name)
        if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
            raise _Problem(where, "is not a valid dataset name")
        if name in KNOWN_SIGNALS:
            raise _Problem(where, "is a known signal name: put it in signals, not "
                                  "extra_signals")
        if not isinstance(sig, ExtraSignal):
            raise _Problem(where, f"must be a fit.droptest.ExtraSignal, got "
                                  f"{type(sig).__name__}")
        extras[name] = sig
    config = _check_config(drop.config)
    y0 = None if drop.initial_state is None else _check_initial_state(drop.initial_state)
    truth = None if drop.truth is None else _check_attrs(drop.truth, "group /truth")
    title = _string(drop.title if drop.title is not None else "", "attribute 'title' of /")
    source = drop.source
    if source is None:
        source = "synthetic" if truth is not None else "measured"
    source = _string(source, "attribute 'source' of /")
    if source not in SOURCES:
        raise _Problem("attribute 'source' of /", f"must be one of {', '.join(SOURCES)}, got "
                                                  f"{source!r}")
    if truth is not None and source != "synthetic":
        raise _Problem("group /truth", f"only a synthetic file carries truth (source is "
                                       f"{source!r})")
    created = drop.created
    if created is None:
        created = datetime.datetime.now(datetime.timezone.utc).replace(
            microsecond=0).isoformat()
    created = _string(created, "attribute 'created' of /")
    return {"time": time, "signals": signals, "config": config, "initial_state": y0,
            "truth": truth, "title": title, "source": source, "created": created,
            "extra_signals": extras}


# -- reading ------------------------------------------------------------------------------

def _require_attr(obj, name: str, where: str):
    if name not in obj.attrs:
        raise _Problem(f"attribute {name!r} of {where}", "missing required attribute")
    return obj.attrs[name]


def _check_version(version: Any) -> int:
    where = "attribute 'format_version' of /"
    if isinstance(version, np.ndarray) and version.size == 1:
        version = version.reshape(())[()]
    if isinstance(version, (bool, np.bool_)) or not isinstance(
            version, (int, float, np.integer, np.floating)):
        raise _Problem(where, f"must be an integer, got {_show(version)}")
    if not (math.isfinite(float(version)) and float(version) == int(version)):
        raise _Problem(where, f"must be an integer, got {_show(version)}")
    version = int(version)
    known = " and ".join(str(v) for v in KNOWN_VERSIONS)
    if version > FORMAT_VERSION:
        raise _Problem(where, f"format_version {version} is from the future: this reader knows "
                              f"versions {known} only (update paradyn-fit)")
    if version not in KNOWN_VERSIONS:
        raise _Problem(where, f"unknown format_version {version} (this reader knows versions "
                              f"{known})")
    return version


def _numeric_dataset(ds, where: str) -> np.ndarray:
    if ds.dtype.kind not in "fiu":
        raise _Problem(where, f"must hold real numbers (float64), has dtype {ds.dtype}")
    return np.asarray(ds[()], dtype=np.float64)


def _member(f, name: str, where: str, kind: str, required: bool = True):
    """``f[name]`` if it is an HDF5 ``kind`` (``"dataset"`` or ``"group"``); ``None`` when it
    is absent and not ``required``."""
    import h5py
    if name not in f:
        if required:
            raise _Problem(where, f"missing required {kind}")
        return None
    obj = f[name]
    if not isinstance(obj, h5py.Dataset if kind == "dataset" else h5py.Group):
        raise _Problem(where, f"must be a {kind}, is a {type(obj).__name__}")
    return obj


def _read_file(f) -> DropTest:
    import h5py

    fmt = _string(_require_attr(f, "format", "/"), "attribute 'format' of /")
    if fmt != FORMAT:
        raise _Problem("attribute 'format' of /", f"must be {FORMAT!r}, got {fmt!r}")
    version = _check_version(_require_attr(f, "format_version", "/"))
    title = _string(f.attrs.get("title", ""), "attribute 'title' of /")
    source = f.attrs.get("source")
    source = None if source is None else _string(source, "attribute 'source' of /")
    created = _string(f.attrs.get("created", ""), "attribute 'created' of /")

    system = _member(f, "system", "group /system", "group")
    text = _string(_require_attr(system, "config", "/system"), "attribute 'config' of /system")
    try:
        config = json.loads(text)
    except json.JSONDecodeError as e:
        raise _Problem("attribute 'config' of /system", f"not valid JSON: {e}") from None
    config = _check_config(config)

    ds = _member(f, "time", "dataset /time", "dataset")
    time = _check_time(_numeric_dataset(ds, "dataset /time"))
    if "units" in ds.attrs:
        units = _string(ds.attrs["units"], "attribute 'units' of /time")
        if units != "s":
            raise _Problem("attribute 'units' of /time", f"must be 's', got {units!r}")
    n = time.shape[0]

    group = _member(f, "signals", "group /signals", "group")
    signals: dict[str, Signal] = {}
    extras: dict[str, ExtraSignal] = {}
    for name in [k for k in KNOWN_SIGNALS if k in group] + [k for k in group
                                                          if k not in KNOWN_SIGNALS]:
        where = _where_signal(name)
        obj = group[name]
        if not isinstance(obj, h5py.Dataset):
            raise _Problem(where, f"must be a dataset, is a {type(obj).__name__} (only "
                                  f"datasets are carried through)")
        if name not in KNOWN_SIGNALS:
            try:
                attrs = {k: _attr_value(v) for k, v in obj.attrs.items()}
            except TypeError as e:
                raise _Problem(where, _one_line(e)) from None
            extras[name] = ExtraSignal(obj[()], attrs, obj.dtype)
            continue
        if format_version_of(name) > version:
            raise _Problem(where, f"is a format_version {format_version_of(name)} signal, but "
                                  f"the file says format_version {version}")
        values = _numeric_dataset(obj, where)
        units = _string(_require_attr(obj, "units", f"/signals/{name}"),
                        f"attribute 'units' of /signals/{name}")
        sigma = obj.attrs.get("sigma")
        if sigma is not None:
            sigma = np.asarray(sigma)
            if sigma.dtype.kind not in "fiu":
                raise _Problem(f"attribute 'sigma' of /signals/{name}",
                               f"must be a number, got {_show(sigma)}")
            sigma = sigma.astype(np.float64)
            if sigma.ndim == 0 or sigma.size == 1 and columns_of(name) is None:
                sigma = float(sigma.reshape(()))
        position = None
        if name in POSITIONED_SIGNALS:
            rwhere = f"attribute 'sensor_position' of /signals/{name}"
            position = np.asarray(_require_attr(obj, "sensor_position", f"/signals/{name}"))
            if position.dtype.kind not in "fiu":
                raise _Problem(rwhere, f"must be 3 numbers (m, body axes), got "
                                       f"{_show(position)}")
            position = position.astype(np.float64)
        signals[name] = _check_signal(name, Signal(values, units, sigma, position), n)
    if not signals:
        raise _Problem("group /signals", f"has no known signal (this version knows "
                                         f"{', '.join(KNOWN_SIGNALS)})")

    ds = _member(f, "initial_state", "dataset /initial_state", "dataset", required=False)
    y0 = None if ds is None else _check_initial_state(
        _numeric_dataset(ds, "dataset /initial_state"))

    group = _member(f, "truth", "group /truth", "group", required=False)
    truth = None
    if group is not None:
        truth = _check_attrs(dict(group.attrs.items()), "group /truth")

    return DropTest(time=time, signals=signals, config=config, initial_state=y0, truth=truth,
                    title=title, source=source, created=created, extra_signals=extras)


def read_droptest(path: str | os.PathLike) -> DropTest:
    """Read and check a drop-test file (docs/droptest.md, format version 1 or 2).

    The file is opened read-only and never modified.

    Raises:
        DropTestError: one line naming the file and the dataset or attribute at fault: a
            missing required attribute, group or dataset; an unknown ``format_version``; a
            signal whose shape does not match ``/time``; a non-finite, non-increasing or too
            short (N < 10) ``/time``; a known signal with no finite sample or the wrong
            ``units``; a version-2 signal (``gyro``, ``accel``) in a version-1 file; an
            ``accel`` without a finite (3,) ``sensor_position``; a ``config`` that fails
            validation; no known signal at all; a file that is not HDF5, is truncated or does
            not exist.
    """
    import h5py

    name = os.fspath(path)
    if not os.path.exists(name):
        raise DropTestError(f"{name}: no such file")
    if os.path.isdir(name):
        raise DropTestError(f"{name}: is a folder, not a drop-test file")
    try:
        try:
            f = h5py.File(name, "r")
        except OSError as e:
            if "lock" not in str(e).lower():
                raise
            f = h5py.File(name, "r", locking=False)     # e.g. a read-only file system
    except OSError as e:
        raise DropTestError(f"{name}: not an HDF5 file, or truncated or corrupt "
                            f"({_one_line(e)})") from None
    try:
        with f:
            return _read_file(f)
    except _Problem as p:
        raise DropTestError(f"{name}: {p}") from None
    except DropTestError as e:
        msg = str(e)
        msg = msg[len("DropTest: "):] if msg.startswith("DropTest: ") else msg
        raise DropTestError(f"{name}: {msg}") from None
    except (OSError, RuntimeError, KeyError, TypeError, ValueError) as e:
        raise DropTestError(f"{name}: cannot read (truncated or corrupt file?): "
                            f"{_one_line(e)}") from None


# -- writing ------------------------------------------------------------------------------

def write_droptest(path: str | os.PathLike, drop: DropTest, *, compression: str | None = "gzip",
                   compression_opts: int | None = 4) -> None:
    """Write ``drop`` to ``path`` (docs/droptest.md), atomically: to a temporary file in the
    same folder, renamed into place when complete. The file says ``format_version``
    :attr:`DropTest.format_version`: 2 when it carries ``gyro`` or ``accel``, else 1 (so a
    drop of version-1 signals gives the file it always gave).

    Numeric datasets are float64, compressed with ``compression`` (gzip by default, with the
    shuffle filter; ``None`` for none). Extra signals are written back as they were read.
    The output holds no timestamps other than the ``created`` attribute, so the same drop
    gives the same bytes.

    Raises:
        DropTestError: ``drop`` is not a :class:`DropTest`.
        paradyn_jax.errors.ParadynError: the folder does not exist or cannot be written
            (:func:`paradyn_jax.io.atomic_path`).
    """
    import h5py
    from paradyn_jax.io import atomic_path

    if not isinstance(drop, DropTest):
        raise DropTestError(f"{os.fspath(path)}: expected a DropTest, got "
                            f"{type(drop).__name__}")
    opts: dict[str, Any] = {"track_times": False}
    if compression is not None:
        opts.update(compression=compression, compression_opts=compression_opts, shuffle=True)

    def numeric(group, name, data):
        return group.create_dataset(name, data=np.asarray(data, dtype=np.float64), **opts)

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = np.int64(drop.format_version)
            f.attrs["title"] = drop.title
            f.attrs["source"] = drop.source
            f.attrs["created"] = drop.created
            system = f.create_group("system")
            system.attrs["config"] = json.dumps(drop.config)
            numeric(f, "time", drop.time).attrs["units"] = "s"
            group = f.create_group("signals")
            for name, sig in drop.signals.items():
                ds = numeric(group, name, sig.values)
                ds.attrs["units"] = sig.units
                if sig.sigma is not None:
                    ds.attrs["sigma"] = (np.float64(sig.sigma) if isinstance(sig.sigma, float)
                                         else np.asarray(sig.sigma, dtype=np.float64))
                if sig.sensor_position is not None:
                    ds.attrs["sensor_position"] = np.asarray(sig.sensor_position, np.float64)
            for name, sig in drop.extra_signals.items():
                ds = group.create_dataset(name, data=sig.values, dtype=sig.dtype,
                                          track_times=False)
                for key, value in sig.attrs.items():
                    _write_attr(ds.attrs, key, value)
            if drop.initial_state is not None:
                f.create_dataset("initial_state", data=drop.initial_state, track_times=False)
            if drop.truth is not None:
                truth = f.create_group("truth", track_order=True)
                for key, value in drop.truth.items():
                    _write_attr(truth.attrs, key, value)
        os.chmod(tmp, _file_mode(path))


def _file_mode(path) -> int:
    """Permissions for a new file at ``path``: those of the file it replaces, else what the
    umask allows (the temporary file of the atomic write is private, 0600)."""
    try:
        return os.stat(path).st_mode & 0o777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _write_attr(attrs, key: str, value: Any) -> None:
    """``attrs[key] = value``, with NumPy unicode arrays stored as variable-length strings."""
    import h5py
    if isinstance(value, np.ndarray) and value.dtype.kind == "U":
        attrs.create(key, value.astype(object), dtype=h5py.string_dtype())
    else:
        attrs[key] = value


def copy_config(drop: DropTest) -> dict:
    """A deep copy of the drop's system configuration (to edit, e.g. a first guess)."""
    return copy.deepcopy(dict(drop.config))
