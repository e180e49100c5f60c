"""numba's ``njit`` with a plain-Python fallback, for the simulator's kernels: :mod:`vihope.jit`'s (one place)."""

from vihope.jit import AVAILABLE, njit

__all__ = ["AVAILABLE", "njit"]
