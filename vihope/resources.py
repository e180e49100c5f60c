"""The one resolver for files shipped in ``assets/`` and ``tasks/``.

From a source checkout they live at the repository root; in an installed wheel they are packaged
under ``vihope/_data/``. ``VIHOPE_DATA_ROOT`` overrides both (a folder holding ``assets/`` and
``tasks/``).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["resource_path", "data_roots"]

_KINDS = ("assets", "tasks")


def data_roots() -> list[Path]:
    """Folders searched, in order, for ``assets/`` and ``tasks/``."""
    roots = []
    env = os.environ.get("VIHOPE_DATA_ROOT")
    if env:
        roots.append(Path(env))
    here = Path(__file__).resolve().parent
    roots.append(here / "_data")          # installed wheel
    roots.append(here.parent)             # source checkout
    return roots


def resource_path(kind: str, relative: str | os.PathLike = "") -> Path:
    """Absolute path of ``<kind>/<relative>``, where kind is 'assets' or 'tasks'.

    Raises:
        ValueError: unknown kind.
        FileNotFoundError: naming every path tried.
    """
    if kind not in _KINDS:
        raise ValueError(f"resource kind must be one of {_KINDS}, got {kind!r}")
    tried = []
    for root in data_roots():
        p = root / kind / relative
        if p.exists():
            return p
        tried.append(str(p))
    raise FileNotFoundError(f"{kind}/{relative} not found; tried: {', '.join(tried)}")
