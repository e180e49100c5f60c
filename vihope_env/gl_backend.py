"""Choose the headless OpenGL backend for MuJoCo rendering, before mujoco is imported."""

from __future__ import annotations

import ctypes.util
import os
from collections.abc import Mapping

__all__ = ["choose_gl_backend", "ensure_gl_backend", "choose_llvmpipe_threads", "ensure_llvmpipe_threads"]

#: Images up to this many pixels render faster on one llvmpipe thread than on several (measured on
#: 2 cores: 128x128 full-observation steps 190-250/s threaded, 240-300/s single; at 256x256 the
#: threads win, 137 vs 120/s).
SINGLE_THREAD_MAX_PIXELS = 200 * 200


def choose_gl_backend(environ: Mapping[str, str], has_egl: bool, has_osmesa: bool) -> str | None:
    """Pure decision: keep a user-set ``MUJOCO_GL``; else egl, then osmesa; None = leave unset.

    With a display (``DISPLAY`` set) and nothing chosen, None lets MuJoCo use GLFW.
    """
    if environ.get("MUJOCO_GL"):
        return environ["MUJOCO_GL"]
    if environ.get("DISPLAY"):
        return None
    if has_egl:
        return "egl"
    if has_osmesa:
        return "osmesa"
    return None


def ensure_gl_backend() -> str | None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) in ``os.environ`` if the user has not; return it."""
    choice = choose_gl_backend(os.environ, ctypes.util.find_library("EGL") is not None,
                               ctypes.util.find_library("OSMesa") is not None)
    if choice and not os.environ.get("MUJOCO_GL"):
        os.environ["MUJOCO_GL"] = choice
        if choice in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", choice)
    return choice


def choose_llvmpipe_threads(environ: Mapping[str, str], width: int, height: int) -> str | None:
    """Pure decision for Mesa's software rasterizer: keep a user-set ``LP_NUM_THREADS``; else "0"
    (rasterize on the calling thread) for images up to :data:`SINGLE_THREAD_MAX_PIXELS`, where the
    threads' hand-offs cost more than they share; else None (llvmpipe's default, one per core).
    Hardware GL drivers ignore the variable."""
    if environ.get("LP_NUM_THREADS") is not None:
        return environ["LP_NUM_THREADS"]
    return "0" if width * height <= SINGLE_THREAD_MAX_PIXELS else None


def ensure_llvmpipe_threads(width: int, height: int) -> str | None:
    """Set ``LP_NUM_THREADS`` per :func:`choose_llvmpipe_threads` if the user has not; return it.

    Must run before the process's first GL context (llvmpipe reads it once, when its screen is
    made); later calls change nothing for contexts already made, and images are identical either way.
    """
    choice = choose_llvmpipe_threads(os.environ, width, height)
    if choice is not None and os.environ.get("LP_NUM_THREADS") is None:
        os.environ["LP_NUM_THREADS"] = choice
    return choice
