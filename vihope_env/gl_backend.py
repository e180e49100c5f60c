"""Choose the headless OpenGL backend for MuJoCo rendering, before mujoco is imported."""

from __future__ import annotations

import ctypes.util
import os
from collections.abc import Mapping

__all__ = ["choose_gl_backend", "ensure_gl_backend"]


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
