"""Wall-time measurements of estimators: batch-1 latency, batch throughput, a paired comparison, and
where one ViHOPE estimate spends its time (:func:`stage_times`).

Shared machines are noisy: a neighbour's load can double a median from one minute to the next
(the shipped checkpoint's batch-1 median read 13.2 ms in session 19 and 26.5 ms three hours later,
in session 20, on the same kind of 2-core host). :func:`compare_latency` therefore times two estimators in alternating rounds in one
process, so that both see the same load, and reports their ratio per round beside the medians.
Anything with ``estimate(frame)`` and ``estimate_batch(frames)`` can be timed (a trained ViHOPE,
a baseline, a tracker).
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
import torch

__all__ = ["measure_latency", "compare_latency", "time_calls", "stage_times"]


def _check(frames: Sequence[Any], name: str, **counts: int) -> list:
    frames = list(frames)
    if not frames:
        raise ValueError(f"{name} needs at least one frame")
    for key, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{key} must be a positive integer, got {value!r}")
    return frames


def time_calls(fn, items: Sequence[Any], count: int, start: int = 0) -> list[float]:
    """Milliseconds of ``fn(item)`` for ``count`` calls cycling through ``items`` from ``start``."""
    times = []
    for i in range(count):
        item = items[(start + i) % len(items)]
        t0 = time.perf_counter()
        fn(item)
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def measure_latency(estimator, frames: Sequence[Any], n: int = 100, warmup: int = 5) -> dict:
    """Batch-1 latency and batch throughput of ``estimator`` on ``frames`` (wall time of ``estimate``).

    Returns:
        ``median_ms_batch1``, ``p90_ms_batch1`` (over ``n`` calls cycling through the frames),
        ``throughput_fps_batch_B`` (frames/s of ``estimate_batch`` on all frames, median of repeats),
        ``batch_size`` (B), ``n``, ``torch_threads``.
    """
    frames = _check(frames, "measure_latency", n=n)
    time_calls(estimator.estimate, frames, warmup)
    times = time_calls(estimator.estimate, frames, n)
    estimator.estimate_batch(frames)
    batch_times = time_calls(estimator.estimate_batch, [frames], max(3, n // 10))
    return {"median_ms_batch1": float(np.median(times)), "p90_ms_batch1": float(np.percentile(times, 90)),
            "throughput_fps_batch_B": float(len(frames) * 1e3 / np.median(batch_times)), "batch_size": len(frames),
            "n": n, "torch_threads": torch.get_num_threads()}


def compare_latency(candidate, baseline, frames: Sequence[Any], rounds: int = 5, per_round: int = 40,
                    warmup: int = 5) -> dict:
    """Batch-1 latency of ``candidate`` against ``baseline``, timed in alternating rounds on the same frames.

    Each round times ``per_round`` ``estimate`` calls of each (the order swaps every round: AB, BA,
    ...), then one ``estimate_batch`` of all frames of each. Per-round medians cancel slow drifts of
    the machine's load; their ratio is the comparison.

    Returns:
        ``candidate`` / ``baseline``: ``median_ms_batch1`` (over all their calls), ``round_medians_ms``
        (one a round), ``throughput_fps_batch_B`` (median over rounds); ``ratio_median`` (median
        over rounds of candidate / baseline round medians; below 1 = the candidate is faster) and
        ``ratio_range`` (its min, max); ``rounds``, ``per_round``, ``batch_size``, ``torch_threads``.
    """
    frames = _check(frames, "compare_latency", rounds=rounds, per_round=per_round)
    if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
        raise ValueError(f"warmup must be a non-negative integer, got {warmup!r}")
    timed = {"candidate": candidate, "baseline": baseline}
    calls: dict[str, list[float]] = {k: [] for k in timed}
    rounds_ms: dict[str, list[float]] = {k: [] for k in timed}
    batch_fps: dict[str, list[float]] = {k: [] for k in timed}
    for est in timed.values():
        time_calls(est.estimate, frames, warmup)
        est.estimate_batch(frames)
    for r in range(rounds):
        order = ("candidate", "baseline") if r % 2 == 0 else ("baseline", "candidate")
        for key in order:
            times = time_calls(timed[key].estimate, frames, per_round, start=r * per_round)
            calls[key] += times
            rounds_ms[key].append(float(np.median(times)))
        for key in order:
            batch_fps[key].append(len(frames) * 1e3 / time_calls(timed[key].estimate_batch, [frames], 1)[0])
    ratios = np.array(rounds_ms["candidate"]) / np.array(rounds_ms["baseline"])
    out: dict[str, Any] = {k: {"median_ms_batch1": float(np.median(calls[k])), "round_medians_ms": rounds_ms[k],
                               "throughput_fps_batch_B": float(np.median(batch_fps[k]))} for k in timed}
    out.update(ratio_median=float(np.median(ratios)), ratio_range=[float(ratios.min()), float(ratios.max())],
               rounds=rounds, per_round=per_round, batch_size=len(frames), torch_threads=torch.get_num_threads())
    return out


def stage_times(estimator, frames: Sequence[Any], n: int = 100, warmup: int = 5) -> dict:
    """Where a :class:`vihope.estimator.ViHOPE`'s batch-1 ``estimate`` spends its time, stage by stage.

    Times ``n`` ``estimate`` calls cycling through ``frames``, and within each call the frame's
    preprocessing (``preprocess``: cropping, back-projection, stacking into tensors) and every
    direct sub-module of the network it runs (forward hooks; for ViHOPE ``encoder`` E_AE,
    ``image_encoder``, ``generator``, ``heads``, ``decoder``). ``rest`` is the call's time outside
    those: the partial cloud and its voxels, the weight-free colour-grid and surface features, and
    the conversion of the outputs. Medians are per stage, so they need not add up to the total's.

    The estimator runs its network on one thread meanwhile (``concurrent`` off, restored after), so
    that the stages follow one another and ``rest`` is the time between them.

    Returns:
        ``{"stages_ms": {stage: median ms}, "median_ms_batch1": total, "n": n}``; a sub-module that
        never ran (the decoder with ``decode_voxels=False``) is left out.
    """
    frames = _check(frames, "stage_times", n=n)
    net = getattr(estimator, "_net", None)
    if not isinstance(net, torch.nn.Module) or not callable(getattr(estimator, "_batch", None)):
        raise ValueError(f"stage_times needs a ViHOPE estimator (one with a network), got {type(estimator).__name__}")
    spent: dict[str, float] = {}
    started: dict[str, float] = {}

    def timed(name: str, fn):
        def call(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] = spent.get(name, 0.0) + (time.perf_counter() - t0) * 1e3
        return call

    def pre_hook(name: str):
        return lambda module, args: started.__setitem__(name, time.perf_counter())

    def post_hook(name: str):
        def hook(module, args, output):
            spent[name] = spent.get(name, 0.0) + (time.perf_counter() - started.pop(name)) * 1e3
        return hook

    handles = []
    for name, module in net.named_children():
        handles += [module.register_forward_pre_hook(pre_hook(name)), module.register_forward_hook(post_hook(name))]
    estimator._batch = timed("preprocess", estimator._batch)          # an instance attribute, removed below
    concurrent = getattr(estimator, "concurrent", False)
    estimator.concurrent = False
    per_stage: dict[str, list[float]] = {}
    totals = []
    try:
        time_calls(estimator.estimate, frames, warmup)
        for i in range(n):
            spent.clear()
            t0 = time.perf_counter()
            estimator.estimate(frames[i % len(frames)])
            total = (time.perf_counter() - t0) * 1e3
            totals.append(total)
            for name, ms in spent.items():
                per_stage.setdefault(name, []).append(ms)
            per_stage.setdefault("rest", []).append(total - sum(spent.values()))
    finally:
        del estimator._batch
        estimator.concurrent = concurrent
        for h in handles:
            h.remove()
    return {"stages_ms": {k: float(np.median(v)) for k, v in per_stage.items()},
            "median_ms_batch1": float(np.median(totals)), "n": n}
