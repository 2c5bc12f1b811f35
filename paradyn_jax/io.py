"""Output files: atomic writes (a temporary file in the destination folder, then a rename, so
a crash never leaves a half-written file under the final name) and the JSON rule of every
``--json`` output (non-finite numbers as null)."""

from __future__ import annotations

import contextlib
import math
import os
import tempfile

from .errors import ParadynError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``, on error
    delete it.

    Raises:
        ParadynError: naming ``path`` when its folder does not exist or is not a folder, or
            when the temporary file cannot be created or renamed onto ``path`` (an
            ``OSError`` there is the user's path, not a bug). Errors raised by the body of
            the ``with`` pass through unchanged.
    """
    path = os.fspath(path)
    shown = os.path.dirname(path) or "."
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        what = "is not a folder" if os.path.exists(folder) else "does not exist"
        raise ParadynError(f"{path}: cannot write: folder {shown} {what}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.",
                                   suffix=suffix + ".tmp", dir=folder)
    except OSError as e:
        raise ParadynError(f"{path}: cannot write: cannot create a temporary file in "
                           f"{shown}: {e.strerror or e}") from None
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates 0600; give the result the mode a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        try:
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, path)
        except OSError as e:
            raise ParadynError(f"{path}: cannot write: {e.strerror or e}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def json_safe(obj):
    """``obj`` with every non-finite float (NaN, inf) as None and NumPy/JAX numbers and
    arrays as plain Python values: what JSON can hold (``allow_nan=False``). The one
    NaN-to-None rule of every ``--json`` output."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (str, bool)) or obj is None:
        return obj
    if isinstance(obj, int) and not isinstance(obj, bool):
        return obj
    arr = np.asarray(obj)
    if arr.dtype.kind in "biu":
        return arr.tolist()
    if arr.dtype.kind == "f":
        if arr.ndim == 0:
            f = float(arr)
            return f if math.isfinite(f) else None
        return [json_safe(v) for v in arr]
    if arr.dtype.kind in "OUS" and arr.ndim:
        return [json_safe(v) for v in arr.tolist()]
    return obj if arr.dtype.kind != "O" else str(obj)


def write_json(path: str | os.PathLike, obj, *, indent: int | None = 2) -> None:
    """Write ``json_safe(obj)`` to ``path`` atomically (:func:`atomic_path`)."""
    import json

    text = json.dumps(json_safe(obj), indent=indent, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
