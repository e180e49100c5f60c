"""Two branches of a ViHOPE forward pass on two cores: an inference-only option of :class:`ViHOPENet`.

At batch 1 on a small CPU the network's pieces are too small for two threads each, so they leave a
core idle. Some of them do not depend on each other: E_AE needs only the voxels while the image
encoder and the weight-free features run, and D_AE needs only the completed latent while the pose
heads run. :func:`run_on` starts such a piece on a worker thread of an executor
(``concurrent.futures``) and returns a handle whose ``result()`` waits for it. The pieces that run
there are frozen TorchScript graphs (:mod:`vihope.models.traced`), which release Python's GIL while
they run, so the two branches overlap. Each runs the same kernels on the same values, so the outputs
are bit for bit those of the sequential pass (tests).

Without an executor, :func:`run_on` defers the call to ``result()``, so the sequential pass runs in
its usual order.
"""

from __future__ import annotations

import contextlib
from concurrent.futures import Executor
from typing import Any, Callable

import torch

__all__ = ["run_on"]


class _Deferred:
    """``fn(*args)`` when :meth:`result` is first called (the sequential pass)."""

    def __init__(self, fn: Callable, args: tuple) -> None:
        self._fn, self._args = fn, args

    def result(self) -> Any:
        return self._fn(*self._args)


def run_on(executor: Executor | None, fn: Callable, *args: Any):
    """``fn(*args)`` on ``executor``'s thread, under the caller's grad and inference mode (both are
    per thread in torch), or deferred when ``executor`` is None. Returns a handle with ``result()``
    (which re-raises the call's exception)."""
    if executor is None:
        return _Deferred(fn, args)
    inference, grad = torch.is_inference_mode_enabled(), torch.is_grad_enabled()

    def call() -> Any:
        with (torch.inference_mode() if inference else contextlib.nullcontext()), torch.set_grad_enabled(grad):
            return fn(*args)

    return executor.submit(call)
