"""The resumable HDF5 sweep file.

Layout (format ``paradyn-sweep``, version 1; every dataset has one entry per case):

```
/                 attrs: format, format_version, config (JSON of the base system),
                         grid (JSON: axes, random ranges, shape, seed, number of cases),
                         settings (JSON: theta0_deg, t1 and the solver configuration's
                         record: solver, rtol, atol, pcoeff, icoeff, max_steps, dt0)
/<name>           float64 (N,): the value of each swept quantity per case (one per axis)
/damping_ratio /period_s /amplitude_deg /final_alpha_deg /descent_speed   float64 (N,)
/cycles /steps    int64 (N,)
/class /status    fixed-length ASCII strings (N,)
/done             uint8 (N,): 1 once the case's results are written
```

The file is created complete (every dataset allocated) under a temporary name and renamed
into place, so it always exists whole. Results then go into the pre-allocated datasets chunk
by chunk; a chunk's ``done`` flags are written and flushed only after its results, so a sweep
killed at any moment leaves at worst some finished cases not marked done, which ``--resume``
computes again (to the same values).
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..errors import SweepFileError
from ..io import atomic_path
from .cases import FLOAT_OUTPUTS, INT_OUTPUTS
from .cases import NAMED_OUTPUTS as STRING_OUTPUTS

FORMAT = "paradyn-sweep"
FORMAT_VERSION = 1
_STR = "S20"
#: Settings that files written before they were recorded hold implicitly.
_IMPLICIT_SETTINGS = {"dt0": None}


def sweep_settings(theta0_deg: float, t1: float, config) -> dict:
    """The ``settings`` attribute of a sweep: the release angle, the record length and the
    solver configuration's record (:meth:`paradyn_jax.SolverConfig.to_record`)."""
    return {"theta0_deg": float(theta0_deg), "t1": float(t1), **config.to_record()}


def create(path: str, values: dict, *, config: dict, grid: dict, settings: dict) -> None:
    """Write a new, empty sweep file atomically."""
    import h5py

    n = len(next(iter(values.values())))
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["config"] = json.dumps(config, sort_keys=True)
            f.attrs["grid"] = json.dumps(grid, sort_keys=True)
            f.attrs["settings"] = json.dumps(settings, sort_keys=True)
            for name, v in values.items():
                f.create_dataset(name, data=np.asarray(v, np.float64))
            for name in FLOAT_OUTPUTS:
                f.create_dataset(name, data=np.full(n, np.nan))
            for name in INT_OUTPUTS:
                f.create_dataset(name, data=np.zeros(n, np.int64))
            for name in STRING_OUTPUTS:
                f.create_dataset(name, data=np.full(n, b"", dtype=_STR))
            f.create_dataset("done", data=np.zeros(n, np.uint8))


def check_compatible(path: str, *, config: dict, grid: dict, settings: dict) -> np.ndarray:
    """Open an existing sweep file for ``--resume``: it must describe the same sweep.
    Returns its ``done`` mask."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise SweepFileError(f"{path}: not a paradyn sweep file (attribute 'format')")
            if int(f.attrs.get("format_version", -1)) != FORMAT_VERSION:
                raise SweepFileError(f"{path}: unknown format_version "
                                     f"{f.attrs.get('format_version')!r}")
            for key, want in (("config", config), ("grid", grid), ("settings", settings)):
                have = json.loads(f.attrs[key])
                if key == "settings":
                    have = {**_IMPLICIT_SETTINGS, **have}
                if have != json.loads(json.dumps(want, sort_keys=True)):
                    raise SweepFileError(
                        f"{path}: attribute '{key}' differs from this sweep's; --resume "
                        f"continues the same sweep only (use another --out)")
            return np.asarray(f["done"][...], bool)
    except OSError as e:
        raise SweepFileError(f"{path}: cannot open as HDF5 ({e})") from None
    except (KeyError, json.JSONDecodeError) as e:
        raise SweepFileError(f"{path}: incomplete sweep file ({e})") from None


class Writer:
    """Writes result chunks into an existing sweep file (kept open for the sweep)."""

    def __init__(self, path: str):
        import h5py

        self.path = path
        self.file = h5py.File(path, "r+")

    def write(self, chunk: dict) -> None:
        idx = np.asarray(chunk["index"])
        order = np.argsort(idx)
        idx = idx[order]
        f = self.file
        for name in FLOAT_OUTPUTS + INT_OUTPUTS:
            f[name][idx] = np.asarray(chunk[name])[order]
        for name in STRING_OUTPUTS:
            f[name][idx] = np.asarray([s.encode() for s in np.asarray(chunk[name])[order]],
                                      dtype=_STR)
        f.flush()
        f["done"][idx] = 1
        f.flush()

    def close(self) -> None:
        self.file.close()


def read(path: str) -> dict:
    """All datasets and the JSON attributes of a sweep file (strings decoded)."""
    import h5py

    if not os.path.exists(path):
        raise SweepFileError(f"{path}: no such file")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise SweepFileError(f"{path}: not a paradyn sweep file (attribute 'format')")
            out = {k: f[k][...] for k in f.keys()}
            attrs = {k: json.loads(f.attrs[k]) for k in ("config", "grid", "settings")}
    except OSError as e:
        raise SweepFileError(f"{path}: cannot open as HDF5 ({e})") from None
    for name in STRING_OUTPUTS:
        out[name] = np.asarray([s.decode() for s in out[name]], dtype=object)
    out["done"] = out["done"].astype(bool)
    out["attrs"] = attrs
    return out
