"""numba's ``njit`` where numba imports, else the plain Python function: the one place of that fallback.

numba is a dependency of the package; :data:`AVAILABLE` is False only on platforms where it cannot
be installed, and then the compiled helpers (the estimator's :mod:`vihope.models.feature_kernels` and :mod:`vihope.preprocess`, the
simulator's :mod:`vihope_env.tactile_kernel` and :mod:`vihope_env.step_kernels`, which import it through
:mod:`vihope_env.jit`) run as ordinary, much slower Python with the same results.
"""

from __future__ import annotations

from typing import Callable, TypeVar

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this is the fallback for odd platforms
    numba = None

__all__ = ["AVAILABLE", "njit"]

AVAILABLE = numba is not None

F = TypeVar("F", bound=Callable)


def njit(fn: F) -> F:
    """``numba.njit(cache=True, nogil=True)(fn)``, or ``fn`` itself without numba."""
    return numba.njit(cache=True, nogil=True)(fn) if AVAILABLE else fn
