"""``vihope-bench latency``: estimator latency at batch 1 (median) and batch throughput, on frames
rendered by the env, with the ICP tracker and one temporal-filter update measured in the same run."""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

__all__ = ["collect_frames", "filter_update_ms", "run_latency", "add_latency_command"]


def collect_frames(n: int = 32, object_name: str = "mustard_bottle", seed: int = 0,
                   with_info: bool = False) -> list:
    """``n`` frames of one scripted trajectory (held-out test seed); with ``with_info``, also the
    first reset's ``info`` (its ``symmetry``, control step), as ``(frames, info)``."""
    import gymnasium as gym
    import vihope_env  # noqa: F401
    from vihope_env.frames import frame_from_obs

    env = gym.make("ViHOPE-InHand-v0", object_name=object_name, max_episode_steps=10**6)
    obs, info = env.reset(seed=seed)
    first_info = info
    dt = float(env.unwrapped.sim_config.timestep * env.unwrapped.sim_config.n_substeps)
    frames = [frame_from_obs(obs, info)]
    zero = np.zeros(env.action_space.shape, np.float32)
    while len(frames) < n:
        obs, _, term, trunc, info = env.step(zero)
        frames.append(frame_from_obs(obs, info))
        if term or trunc:
            obs, info = env.reset(seed=seed + len(frames))
    env.close()
    return (frames, {**first_info, "dt": dt}) if with_info else frames


def filter_update_ms(estimates: list, symmetry: dict | None, dt: float, repeats: int = 200) -> float:
    """Median wall time (ms) of one :meth:`vihope.filter.PoseFilter.update` with the shipped ViHOPE
    filter file, cycling through ``estimates`` (the track is re-initialised each pass)."""
    from vihope.filter import PoseFilter, load_filter_config
    from vihope.resources import resource_path
    from vihope.symmetry import Symmetry

    config = load_filter_config(resource_path("assets", "filter/pose_filter_vihope.json"), dt=dt)
    flt = PoseFilter(Symmetry.from_dict(symmetry) if symmetry else None, config)
    times = []
    for i in range(repeats):
        if i % len(estimates) == 0:
            flt.reset()
            flt.update(estimates[0])
            continue
        t0 = time.perf_counter()
        flt.update(estimates[i % len(estimates)])
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def run_latency(checkpoint: str | None = None, n: int = 100, batch_size: int = 32, baseline: str | None = None,
                rounds: int = 5, stages: bool = False, decode_voxels: bool = True,
                threads: int | None = None) -> dict:
    """Latency of the checkpoint's estimator (None = shipped ViHOPE), of ICP and of one filter update
    (on the estimator's outputs), same frames, same run. With ``baseline`` (a checkpoint path or
    shipped name), also :func:`vihope.timing.compare_latency` of the two in ``rounds`` alternating
    rounds of ``n`` calls each, under ``"comparison"``. With ``stages``, also the batch-1 time of
    each stage (:func:`vihope.timing.stage_times`), under ``"stages"``. ``decode_voxels=False`` times
    the estimators without decoding the completed shape (pose only; ``"decode_voxels"`` in the output).
    ``threads`` sets ``torch.set_num_threads`` (process-wide) before the estimators load, so their
    worker thread (:attr:`vihope.estimator.ViHOPE.concurrent`) starts with it too; None keeps torch's
    default (one per core). ``"torch_threads"`` in the output says which ran, ``"cpu"``
    (:func:`vihope_env.bench.provenance.cpu_info`) on what: the same network is 3 ms on one of this
    project's 2-core hosts and 18 ms on another."""
    import torch

    from vihope.estimator import load_estimator, measure_latency, resolve_checkpoint
    from vihope.timing import compare_latency, stage_times, time_calls
    from vihope_env.bench.provenance import cpu_info
    from vihope_env.estimators import make_icp_tracker

    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"latency: threads must be a positive integer or None, got {threads!r}")
        torch.set_num_threads(threads)
    path = resolve_checkpoint(checkpoint)
    base_path = None if baseline is None else resolve_checkpoint(baseline)
    for p in (path, base_path):     # a missing file fails before any frame is recorded or timed
        if p is not None and not os.path.isfile(p):
            raise FileNotFoundError(f"checkpoint file {os.fspath(p)} does not exist")
    frames, info = collect_frames(batch_size, with_info=True)
    est = load_estimator(path, decode_voxels=decode_voxels)
    out = {"checkpoint": str(path), "torch_threads": torch.get_num_threads(), "decode_voxels": decode_voxels,
           "cpu": cpu_info(), "estimator": measure_latency(est, frames, n=n)}
    out["filter_update_median_ms"] = filter_update_ms([est.estimate(f) for f in frames],
                                                      info.get("symmetry"), info["dt"])
    if stages:
        out["stages"] = stage_times(est, frames, n=n)
    icp = make_icp_tracker(["mustard_bottle"])
    out["icp_median_ms_batch1"] = float(np.median(time_calls(icp.estimate, frames, min(n, 50))))
    if base_path is not None:
        out["comparison"] = {"candidate_checkpoint": str(path), "baseline_checkpoint": str(base_path),
                             **compare_latency(est, load_estimator(base_path, decode_voxels=decode_voxels), frames,
                                                rounds=rounds, per_round=n)}
    return out


def add_latency_command(sub) -> None:
    """Register ``latency`` on the vihope-bench sub-parser."""
    p = sub.add_parser("latency", help="estimator latency (batch 1 median) and batch throughput")
    p.add_argument("--checkpoint", default=None, help="checkpoint path or shipped name (default: the shipped ViHOPE)")
    p.add_argument("-n", type=int, default=100, help="timed repeats (per round with --baseline)")
    p.add_argument("--batch-size", type=int, default=32, help="frames recorded; the batch of the throughput figure")
    p.add_argument("--baseline", default=None,
                   help="a second checkpoint timed against --checkpoint in alternating rounds, same process and frames")
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds with --baseline")
    p.add_argument("--stages", action="store_true",
                   help="also the batch-1 median of each stage: preprocessing, each network module, the rest")
    p.add_argument("--no-voxels", action="store_true",
                   help="pose only: the estimators do not decode the completed voxels (ViHOPE(decode_voxels=False))")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads for the whole run (default: torch's, one per core); the benchmark suites "
                        "run ViHOPE with 1")

    def _run(args: argparse.Namespace) -> int:
        for name in ("n", "batch_size", "rounds", "threads"):
            if getattr(args, name) is not None and getattr(args, name) < 1:
                raise ValueError(f"latency: --{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
        print(json.dumps(run_latency(args.checkpoint, args.n, args.batch_size, args.baseline, args.rounds,
                                      args.stages, not args.no_voxels, args.threads), indent=2))
        return 0

    p.set_defaults(func=_run)
