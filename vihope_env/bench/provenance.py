"""What a benchmark run ran on: digests of the recorded frames and the software/hardware underneath.

Benchmark numbers are bit-for-bit only on one stack. The same MuJoCo, seeds and code gave the quick
suite's ViHOPE 42.7 deg on one host and 33.0 deg on another (session 16, README): the true poses agreed,
the rendered frames did not. :func:`trajectory_digests` tells two runs' frames apart per sensor, so a
user comparing numbers with the README can see whether their simulator produced the same inputs;
:func:`runtime_info` names what differs (package versions, the GL renderer, the CPU's vector units).
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
from importlib import metadata
from typing import Any, Iterable

import numpy as np

__all__ = ["trajectory_digests", "runtime_info", "cpu_info", "provenance_markdown", "TRACKED_PACKAGES", "SIMD_FLAGS"]

#: Packages whose version can change a run's frames or estimates.
TRACKED_PACKAGES = ("mujoco", "dm-control", "numpy", "scipy", "torch", "trimesh", "embreex", "PyOpenGL",
                    "gymnasium", "filterpy")

#: CPU flags that change which vector code llvmpipe, numpy and torch run.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "amx_tile")


def _update(h: "hashlib._Hash", a: np.ndarray) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def trajectory_digests(trajectories: Iterable[Any]) -> dict[str, str]:
    """SHA-256 digests (first 16 hex digits) of recorded trajectories, one per stream.

    Args:
        trajectories: :class:`vihope_env.bench.rollout.RecordedTrajectory` (``object_name``, ``seed``,
            ``poses (T, 7)``, ``frames`` with ``rgb``, ``depth``, ``mask``, ``K``, ``tactile_points``).
    Returns:
        ``{"truth", "rgb", "depth", "mask", "tactile"}``: ``truth`` covers the object names, seeds and true
        poses (the physics); the others each sensor's bytes, ``depth`` with the intrinsics. Equal digests mean
        bit-identical streams; a changed ``rgb``/``depth`` with an equal ``truth`` points at the renderer.
    """
    streams = {k: hashlib.sha256() for k in ("truth", "rgb", "depth", "mask", "tactile")}
    for t in trajectories:
        streams["truth"].update(f"{t.object_name}:{int(t.seed)};".encode())
        _update(streams["truth"], np.asarray(t.poses, np.float64))
        for f in t.frames:
            _update(streams["rgb"], f.rgb)
            _update(streams["depth"], f.depth)
            _update(streams["depth"], np.asarray(f.K, np.float64))
            _update(streams["mask"], np.asarray(f.mask) != 0)
            _update(streams["tactile"], np.asarray(f.tactile_points, np.float32))
    return {k: h.hexdigest()[:16] for k, h in streams.items()}


def cpu_info() -> dict[str, Any]:
    """``{"model", "simd", "cores", "torch_capability"}``: model name and the vector-unit flags of the
    first CPU (Linux ``/proc/cpuinfo``; elsewhere ``platform.processor()`` and ``simd`` None), the
    logical core count, and the vector unit torch's kernels dispatch to (``"AVX2"``, ``"AVX512"``, ...;
    None without torch). The same network runs 3-18 ms a frame across this project's 2-core hosts
    (README, "Speed"): a latency figure means little without these."""
    model, flags = None, None
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and model is None:
                    model = value.strip()
                elif key.strip() == "flags" and flags is None:
                    have = set(value.split())
                    flags = [f for f in SIMD_FLAGS if f in have]
                if model is not None and flags is not None:
                    break
    except OSError:
        pass
    return {"model": model or platform.processor() or "unknown", "simd": flags, "cores": os.cpu_count(),
            "torch_capability": _torch_capability()}


def _torch_capability() -> str | None:
    """``torch.backends.cpu.get_cpu_capability()``, None where torch is not installed."""
    try:
        import torch
    except ImportError:
        return None
    return str(torch.backends.cpu.get_cpu_capability())


def _gl() -> dict[str, str]:
    """The OpenGL vendor, renderer and version strings of a MuJoCo context (``MUJOCO_GL`` as set)."""
    try:
        import mujoco
        from OpenGL import GL

        ctx = mujoco.GLContext(8, 8)
        try:
            ctx.make_current()
            return {k: GL.glGetString(getattr(GL, f"GL_{k.upper()}")).decode()
                    for k in ("vendor", "renderer", "version")}
        finally:
            ctx.free()
    except Exception as e:   # provenance is best effort: a missing GL stack must not fail the benchmark
        return {"error": f"{type(e).__name__}: {e}"}


def _debian_package(name: str) -> str | None:
    """A Debian package's installed version (``dpkg-query``), None where there is no dpkg or no package."""
    try:
        out = subprocess.run(["dpkg-query", "-W", "-f", "${Version}", name], capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def runtime_info(gl: bool = True) -> dict[str, Any]:
    """What this process runs on: Python, OS, CPU, package versions, the GL stack.

    Args:
        gl: also open a MuJoCo GL context to read the renderer strings (False: skip, e.g. without a display).
    Returns:
        ``{"python", "platform", "cpu": cpu_info(), "packages": {name: version | None},
        "mesa_package": str | None, "gl": {...}}``.
    """
    packages: dict[str, str | None] = {}
    for name in TRACKED_PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    info: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform(), "cpu": cpu_info(),
                            "packages": packages, "mesa_package": _debian_package("libgl1-mesa-dri")}
    if gl:
        info["gl"] = _gl()
    return info


def provenance_markdown(provenance: dict[str, Any]) -> list[str]:
    """Report lines for ``{"frames": trajectory_digests(...), "runtime": runtime_info()}``."""
    rt, digests = provenance["runtime"], provenance["frames"]
    pk = ", ".join(f"{k} {v}" for k, v in rt["packages"].items() if v is not None)
    gl = rt.get("gl", {})
    gl_text = f"{gl['renderer']}, {gl['version']}" if "renderer" in gl else gl.get("error", "not read")
    cpu = rt["cpu"]
    return ["## Provenance", "",
            "Frame digests (SHA-256, first 16 hex digits of each recorded stream; equal digests, bit-identical "
            "inputs): " + ", ".join(f"{k} `{v}`" for k, v in digests.items()) + ".  ",
            f"CPU: {cpu['model']} ({', '.join(cpu['simd'] or ['flags unknown'])}{_cores_and_kernels(cpu)}); GL: {gl_text}"
            + (f" (Debian libgl1-mesa-dri {rt['mesa_package']})" if rt.get("mesa_package") else "") + ".  ",
            f"Python {rt['python']} on {rt['platform']}; {pk}.", ""]


def _cores_and_kernels(cpu: dict[str, Any]) -> str:
    """``"; 2 cores, torch kernels AVX512"`` from :func:`cpu_info`'s fields (empty for results files
    written before they were recorded)."""
    parts = ([f"{cpu['cores']} cores"] if cpu.get("cores") else []) + (
        [f"torch kernels {cpu['torch_capability']}"] if cpu.get("torch_capability") else [])
    return "; " + ", ".join(parts) if parts else ""
