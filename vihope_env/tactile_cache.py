"""An on-disk cache of prefilled tactile lookup grids, so every control step reads a filled grid.

Filled lazily, the grid of :class:`vihope_env.tactile_field.NearestSampleField` costs k-d tree
queries whenever taxels reach cells not seen before: about 0.3 ms per control step over the first
thousands of steps of an object, as much as the tactile computation itself. :func:`prefill_cached`
fills, once per object and machine, every cell a taxel can read a non-zero pressure from (from
``far_distance`` outside the surface, beyond which cells are known to read 0, to ``inside`` within
it; about 1 s for the largest default object) and stores the grid; later builds load it in
milliseconds. Cell values do not depend on when a cell is filled, so readings are the same with or
without the cache.

Location: ``$VIHOPE_ENV_CACHE``, else ``$XDG_CACHE_HOME/vihope_env``, else ``~/.cache/vihope_env``.
Files are named by a hash of everything the grid depends on (samples, margin, cell size, the
prefill shell, a format version) and written atomically (temporary name, then rename), so parallel
workers and killed processes never leave a half-written grid that is taken as complete. A file that
cannot be read or does not match is rebuilt; a cache folder that cannot be written is skipped.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from vihope_env.tactile_field import NearestSampleField

__all__ = ["cache_dir", "prefill_cached", "FORMAT_VERSION", "INSIDE"]

FORMAT_VERSION = 1
#: Prefill depth inside the surface (m): pads squeezing the object reach ~7 mm deep; deeper cells fill lazily.
INSIDE = 0.010


def cache_dir() -> Path:
    """The cache folder (not created here)."""
    env = os.environ.get("VIHOPE_ENV_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "vihope_env"


def _key(field: NearestSampleField, outside: float, inside: float) -> str:
    h = hashlib.sha256()
    h.update(f"v{FORMAT_VERSION}|{field.margin!r}|{field.cell!r}|{tuple(int(s) for s in field.shape)}|"
             f"{outside!r}|{inside!r}|{field.n_far_outside}".encode())
    h.update(np.ascontiguousarray(field.lo, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(field.planes, dtype=np.float64).tobytes())
    return h.hexdigest()[:24]


def _load(path: Path, field: NearestSampleField) -> bool:
    try:
        with np.load(path, allow_pickle=False) as z:
            index = z["index"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return False
    n = field.planes.shape[0]
    if index.shape != field.index.shape or index.dtype != np.int32 or index.min() < -2 or index.max() >= n:
        return False
    field.index[:] = index
    return True


def _store(path: Path, field: NearestSampleField) -> bool:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, index=field.index)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        return False
    return True


def prefill_cached(field: NearestSampleField, inside: float = INSIDE, folder: str | os.PathLike | None = None
                   ) -> str:
    """Fill ``field`` for every cell from ``field.nonzero_reach`` outside to ``inside`` (m) inside the
    surface, from the disk cache when it holds this grid.

    Args:
        field: a freshly built grid (nothing filled lazily yet, or only cells of this shell).
        inside: prefill depth inside the surface (m).
        folder: cache folder; None = :func:`cache_dir`.
    Returns:
        "loaded", "built" (and stored), or "built, not cached" (the folder is not writable).
    """
    outside = float(field.nonzero_reach)
    path = Path(folder if folder is not None else cache_dir()) / f"tactile_grid_{_key(field, outside, inside)}.npz"
    if path.exists() and _load(path, field):
        return "loaded"
    field.prefill(outside, inside)
    return "built" if _store(path, field) else "built, not cached"
