"""Environment speed: env.step/s for physics + tactile, for the full observation, and for the peer
``HandManipulateBlock_ContinuousTouchSensors-v1`` (Gymnasium-Robotics) in the same run.

Speeds are medians over repeats (these machines are shared and noisy); only ``env.step`` calls are
timed (episode resets, which settle the grasp, are not), for our env and the peer alike. With numba
available, physics + tactile is also measured on the numpy tactile path (``VIHOPE_ENV_NUMBA=0``).

The ratio to the peer comes from *paired* blocks: the peer runs in a server process kept alive
beside ours, and blocks of our env and of the peer alternate, so that the host's load drifts (seen
to move either rate by 30 % within a minute) hit both sides of each pair alike; the reported ratio is
the median of the per-pair ratios.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

import numpy as np

from vihope_env import tactile_kernel
from vihope_env.bench.block_server import BLOCK_LOOP, BlockServer

__all__ = ["measure_env", "measure_paired", "measure_tactile_backends", "run_perf"]

PEER_ID = "HandManipulateBlock_ContinuousTouchSensors-v1"

_PEER_SERVER = r"""
import json, sys, time, numpy as np
import gymnasium as gym, gymnasium_robotics
gym.register_envs(gymnasium_robotics)
env = gym.make("%s")
env.reset(seed=0)
zero = np.zeros(env.action_space.shape, np.float32)
for _ in range(20):
    env.step(zero)
import mujoco
print(json.dumps({"ready": True, "mujoco": mujoco.__version__}), flush=True)
""" + BLOCK_LOOP


def _timed_block(env, action: np.ndarray, steps: int) -> float:
    """env.step/s over ``steps`` steps; only ``env.step`` is timed (resets, which settle the grasp,
    are not: the peer server does the same)."""
    spent = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        spent += time.perf_counter() - t0
        if term or trunc:
            env.reset()
    return steps / spent


def measure_paired(python: str | None = None, steps: int = 200, peer_steps: int = 500, repeats: int = 5,
                   **make_kwargs: Any) -> dict[str, Any]:
    """Our env (``make_kwargs``) and the peer in alternating blocks; medians and the paired ratio.

    Returns ``{"available": False, "reason": ...}`` when the peer cannot run in ``python``.
    """
    python = python or default_peer_python()
    try:
        peer = BlockServer([python, "-c", _PEER_SERVER % PEER_ID], f"{PEER_ID} not runnable with {python}")
    except (OSError, RuntimeError, ValueError) as exc:
        return {"available": False, "reason": str(exc)}
    env, zero = _warm_env(**make_kwargs)
    try:
        ours, theirs = [], []
        for _ in range(repeats):
            ours.append(_timed_block(env, zero, steps))
            theirs.append(peer.block(peer_steps))
    finally:
        env.close()
        peer.close()
    ratios = np.array(ours) / np.array(theirs)
    return {"available": True, "python": python, "mujoco": peer.hello["mujoco"],
            "ours_steps_per_s": float(np.median(ours)), "peer_steps_per_s": float(np.median(theirs)),
            "ratio_median": float(np.median(ratios)), "ratios": [round(float(r), 3) for r in ratios]}


def _warm_env(numba: bool | None = None, **make_kwargs: Any):
    """``(env, zero action)``: ``ViHOPE-InHand-v0`` made with ``make_kwargs``, reset (seed 0) and
    stepped 10 times, as every measurement here starts.

    ``numba`` picks the tactile path (True: numba, False: numpy; None: the default). The choice is
    read from ``VIHOPE_ENV_NUMBA`` when the env is made, and the variable is restored afterwards.
    """
    import gymnasium as gym
    import vihope_env  # noqa: F401

    previous = os.environ.get("VIHOPE_ENV_NUMBA")
    if numba is not None:
        os.environ["VIHOPE_ENV_NUMBA"] = "1" if numba else "0"
    try:
        env = gym.make("ViHOPE-InHand-v0", max_episode_steps=10**9, **make_kwargs)
    finally:
        if previous is None:
            os.environ.pop("VIHOPE_ENV_NUMBA", None)
        else:
            os.environ["VIHOPE_ENV_NUMBA"] = previous
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    for _ in range(10):
        env.step(zero)
    return env, zero


def measure_tactile_backends(steps: int = 200, repeats: int = 15) -> dict[str, Any]:
    """Physics + tactile with the numba and the numpy tactile paths, in alternating blocks of one
    process (measured a minute apart, host drift once made numpy look faster); paired medians."""
    envs = [_warm_env(flag, modalities=("tactile", "proprio")) for flag in (True, False)]
    try:
        rates: list[list[float]] = [[], []]
        for _ in range(repeats):
            for (env, zero), out in zip(envs, rates):
                out.append(_timed_block(env, zero, steps))
    finally:
        for env, _ in envs:
            env.close()
    ratios = np.array(rates[0]) / np.array(rates[1])
    return {"numba_steps_per_s": float(np.median(rates[0])), "numpy_steps_per_s": float(np.median(rates[1])),
            "numba_over_numpy_median": float(np.median(ratios))}


def measure_env(steps: int = 200, repeats: int = 5, **make_kwargs: Any) -> dict[str, float]:
    """Median env.step/s of ``ViHOPE-InHand-v0`` made with ``make_kwargs`` (zero actions)."""
    env, zero = _warm_env(**make_kwargs)
    rates = [_timed_block(env, zero, steps) for _ in range(repeats)]
    env.close()
    return {"steps_per_s": float(np.median(rates)), "ms_per_step": float(1000.0 / np.median(rates))}


def default_peer_python() -> str:
    """``.venv-peer/bin/python`` of the checkout when ``scripts/setup_peer.sh`` made it, else this interpreter."""
    from pathlib import Path

    peer = Path(__file__).resolve().parents[2] / ".venv-peer" / "bin" / "python"
    return str(peer) if peer.exists() else sys.executable


def run_perf(peer_python: str | None = None, steps: int = 200, repeats: int = 5) -> dict[str, Any]:
    """All speed numbers of the README in one run."""
    result: dict[str, Any] = {}
    result["physics_tactile"] = measure_env(steps, repeats, modalities=("tactile", "proprio"))
    result["physics_tactile_32x32"] = measure_env(steps, repeats, modalities=("tactile", "proprio"),
                                                  tactile_resolution=32)
    result["full_observation"] = measure_env(steps, repeats)
    result["tactile_backend"] = "numba" if tactile_kernel.enabled_by_default() else "numpy"
    if tactile_kernel.enabled_by_default():   # the same step with the numpy tactile path, for comparison
        backends = measure_tactile_backends(steps, 3 * repeats)
        result["physics_tactile_numpy_path"] = {"steps_per_s": backends["numpy_steps_per_s"],
                                                "ms_per_step": 1000.0 / backends["numpy_steps_per_s"]}
        result["numba_vs_numpy_paired"] = backends
    # Many pairs: the host's noise is fast (per-pair ratios of 200-step blocks ranged 1.0-2.9 in one
    # run), and the median of many pairs settles where a few long blocks do not. Blocks much shorter
    # than 200 steps start each side on caches the other process has just evicted, which costs our
    # env (its tactile lookup grids are megabytes) more than the peer.
    paired = measure_paired(peer_python, steps=steps, peer_steps=steps, repeats=3 * repeats,
                            modalities=("tactile", "proprio"))
    if paired["available"]:
        result["peer"] = {"available": True, "steps_per_s": paired["peer_steps_per_s"],
                          "mujoco": paired["mujoco"], "python": paired["python"]}
        result["physics_tactile_paired"] = paired
        result["physics_tactile_vs_peer"] = paired["ratio_median"]
    else:
        result["peer"] = paired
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
