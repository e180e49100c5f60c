"""Environment speed: env.step/s for physics + tactile, for the full observation, and for the peer
``HandManipulateBlock_ContinuousTouchSensors-v1`` (Gymnasium-Robotics) in the same run.

Speeds are medians over repeats (these machines are shared and noisy); only ``env.step`` calls are
timed (episode resets, which settle the grasp, are not), for our env and the peer alike. With numba
available, physics + tactile is also measured on the numpy tactile path (``VIHOPE_ENV_NUMBA=0``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np

from vihope_env import tactile_kernel

__all__ = ["measure_env", "measure_peer", "run_perf"]

PEER_ID = "HandManipulateBlock_ContinuousTouchSensors-v1"

_PEER_SNIPPET = r"""
import json, sys, time, numpy as np
import gymnasium as gym, gymnasium_robotics
gym.register_envs(gymnasium_robotics)
env = gym.make("%s")
env.reset(seed=0)
steps, repeats = %d, %d
rates = []
zero = np.zeros(env.action_space.shape, np.float32)
for _ in range(repeats):
    spent = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(zero)
        spent += time.perf_counter() - t0
        if term or trunc:
            env.reset()
    rates.append(steps / spent)
import mujoco
print(json.dumps({"steps_per_s": float(np.median(rates)), "mujoco": mujoco.__version__}))
"""


def measure_env(steps: int = 200, repeats: int = 5, **make_kwargs: Any) -> dict[str, float]:
    """Median env.step/s of ``ViHOPE-InHand-v0`` made with ``make_kwargs`` (zero actions)."""
    import gymnasium as gym
    import vihope_env  # noqa: F401

    env = gym.make("ViHOPE-InHand-v0", max_episode_steps=10**9, **make_kwargs)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    for _ in range(10):
        env.step(zero)
    rates = []
    for _ in range(repeats):
        spent = 0.0  # env.step only: resets (grasp settling) are timed out, for the peer too
        for _ in range(steps):
            t0 = time.perf_counter()
            _, _, term, trunc, _ = env.step(zero)
            spent += time.perf_counter() - t0
            if term or trunc:
                env.reset()
        rates.append(steps / spent)
    env.close()
    return {"steps_per_s": float(np.median(rates)), "ms_per_step": float(1000.0 / np.median(rates))}


def default_peer_python() -> str:
    """``.venv-peer/bin/python`` of the checkout when ``scripts/setup_peer.sh`` made it, else this interpreter."""
    from pathlib import Path

    peer = Path(__file__).resolve().parents[2] / ".venv-peer" / "bin" / "python"
    return str(peer) if peer.exists() else sys.executable


def measure_peer(python: str | None = None, steps: int = 500, repeats: int = 5) -> dict[str, Any]:
    """Run the peer env in ``python`` (an interpreter with gymnasium-robotics and mujoco <= 3.11).

    Returns ``{"available": False, "reason": ...}`` when it cannot be imported there.
    """
    python = python or default_peer_python()
    code = _PEER_SNIPPET % (PEER_ID, steps, repeats)
    try:
        proc = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"available": False, "reason": str(exc)}
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["unknown error"])[-1]
        return {"available": False, "reason": f"{PEER_ID} not runnable with {python}: {last}"}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["available"] = True
    out["python"] = python
    return out


def run_perf(peer_python: str | None = None, steps: int = 200, repeats: int = 5) -> dict[str, Any]:
    """All speed numbers of the README in one run."""
    result: dict[str, Any] = {}
    result["physics_tactile"] = measure_env(steps, repeats, modalities=("tactile", "proprio"))
    result["physics_tactile_32x32"] = measure_env(steps, repeats, modalities=("tactile", "proprio"),
                                                  tactile_resolution=32)
    result["full_observation"] = measure_env(steps, repeats)
    result["tactile_backend"] = "numba" if tactile_kernel.enabled_by_default() else "numpy"
    if tactile_kernel.enabled_by_default():   # the same step with the numpy tactile path, for comparison
        previous = os.environ.get("VIHOPE_ENV_NUMBA")
        os.environ["VIHOPE_ENV_NUMBA"] = "0"
        try:
            result["physics_tactile_numpy_path"] = measure_env(steps, repeats, modalities=("tactile", "proprio"))
        finally:
            if previous is None:
                os.environ.pop("VIHOPE_ENV_NUMBA", None)
            else:
                os.environ["VIHOPE_ENV_NUMBA"] = previous
    result["peer"] = measure_peer(peer_python, steps=max(steps, 500), repeats=repeats)
    if result["peer"].get("available"):
        result["physics_tactile_vs_peer"] = (result["physics_tactile"]["steps_per_s"]
                                             / result["peer"]["steps_per_s"])
    return result


def measure_drop_rate(seeds: int = 10, trajectory: str = "mixed") -> dict[str, Any]:
    """Share of scripted trajectories (zero actions) whose object leaves the hand, per object."""
    import gymnasium as gym
    import vihope_env  # noqa: F401
    from vihope_env.objects.ycb_catalog import default_object_names

    out: dict[str, Any] = {}
    for name in default_object_names():
        env = gym.make("ViHOPE-InHand-v0", object_name=name, trajectory=trajectory,
                       modalities=("tactile", "proprio"))
        zero = np.zeros(env.action_space.shape, np.float32)
        dropped = 0
        for seed in range(seeds):
            env.reset(seed=seed)
            while True:
                _, _, term, trunc, _ = env.step(zero)
                if term or trunc:
                    dropped += int(term)
                    break
        env.close()
        out[name] = dropped / seeds
    out["all"] = float(np.mean([v for k, v in out.items()]))
    return out
