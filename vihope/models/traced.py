"""Frozen TorchScript graphs of a ViHOPE network's weight-bearing trunk, for inference: same outputs, bit for bit.

At batch 1 on a small CPU each eager PyTorch operation carries a per-call cost that is a large share
of its work (README, "Speed"). :func:`trace_for_inference` traces E_AE, the image encoder, the
generator and D_AE once (``torch.jit.trace``), freezes each graph (``torch.jit.freeze``: weights
inlined as constants, the Python module calls gone) and puts a :class:`TracedModule` in each one's
place. The graphs run the same kernels on the same values, so the outputs are identical to the eager
modules' (tests hold them equal at batch 1 and 5); in a throwaway timing (session 25) the four took
0.67-0.85 times their eager time at batch 1, the image encoder least.

The pose heads stay eager: their time is reading the ensemble's weights, which tracing does not change,
and their batch-1 and batch-B paths differ (:mod:`vihope.models.head_ensemble`). The weight-free
features (partial cloud, voxels, colour grid, surface orientation) hold data-dependent sizes that a
trace would fix; the colour grid and the surface orientation are compiled loops instead
(:mod:`vihope.models.feature_kernels`).
"""

from __future__ import annotations

import warnings
from typing import Sequence

import torch
from torch import nn

__all__ = ["TRACED_MODULES", "TracedModule", "trace_for_inference"]

#: The ViHOPENet children :func:`trace_for_inference` replaces.
TRACED_MODULES = ("encoder", "image_encoder", "generator", "decoder")


class _Present(nn.Module):
    """``module`` called with the given tensors in the places of its non-None arguments (a trace takes tensors only)."""

    def __init__(self, module: nn.Module, present: Sequence[bool]) -> None:
        super().__init__()
        self.module = module
        self.present = tuple(present)

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        it = iter(tensors)
        return self.module(*[next(it) if p else None for p in self.present])


class TracedModule(nn.Module):
    """A module's frozen TorchScript graph, called as the module was (any batch size).

    ``forward(*args)``: the module's positional arguments, None where the trace had None (No-Vis-GAN's
    absent condition). Inputs are checked against the traced shapes past the batch axis, with a
    ``ValueError`` naming both, since the trace itself no longer runs the module's own checks.

    Args:
        module: the module, in eval mode. example_inputs: one call's arguments (tensors or None).
        name: for error messages.
    """

    def __init__(self, module: nn.Module, example_inputs: Sequence[torch.Tensor | None], name: str) -> None:
        super().__init__()
        self.name = name
        self.present = tuple(x is not None for x in example_inputs)
        tensors = tuple(x for x in example_inputs if x is not None)
        self.shapes = tuple(tuple(x.shape[1:]) for x in tensors)
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)   # the modules' own shape checks, traced away
            warnings.simplefilter("ignore", DeprecationWarning)        # torch.jit.trace's, from torch 2.13 (module doc)
            graph = torch.jit.trace(_Present(module, self.present).eval(), tensors, check_trace=False)
            self.graph = torch.jit.freeze(graph.eval())

    def forward(self, *args: torch.Tensor | None) -> torch.Tensor:
        if len(args) != len(self.present) or any((a is not None) != p for a, p in zip(args, self.present)):
            raise ValueError(f"the traced {self.name} takes {len(self.present)} arguments "
                             f"(None at {[i for i, p in enumerate(self.present) if not p]}), got "
                             f"{[None if a is None else tuple(a.shape) for a in args]}")
        tensors = [a for a in args if a is not None]
        for x, shape in zip(tensors, self.shapes):
            if x.ndim != len(shape) + 1 or tuple(x.shape[1:]) != shape:
                raise ValueError(f"the traced {self.name} expects (B, {', '.join(map(str, shape))}) inputs, "
                                 f"got {tuple(x.shape)}")
        return self.graph(*tensors)


def trace_for_inference(net: nn.Module, example_batch: dict[str, torch.Tensor]) -> dict[str, str]:
    """Replace a ViHOPENet's :data:`TRACED_MODULES` by :class:`TracedModule` graphs, in place.

    ``net``: an inference copy (:func:`vihope.models.fusion.inference_copy`), never a model that will
    train (a frozen graph holds today's weights). ``example_batch``: one preprocessed batch; its values
    only fix the traced shapes past the batch axis (:func:`vihope.estimator.example_frame` gives one).

    Returns:
        ``{module name: "traced"}``, or the reason a module stayed eager (a module that cannot be
        traced, such as a user's own, keeps working as it was; a warning names it).
    """
    from vihope.models.inputs import image_tensor   # noqa: PLC0415 - avoids an import cycle with vihope_net
    from vihope.models.vihope_net import ViHOPENet  # noqa: PLC0415

    if not isinstance(net, ViHOPENet):
        raise ValueError(f"trace_for_inference expects a ViHOPENet, got {type(net).__name__}")
    with torch.no_grad():
        enc = net.encode_inputs(example_batch)
        latent = net.complete(enc["latent_partial"], enc["image_feature"])
    examples = {"encoder": (enc["partial_voxels"],), "image_encoder": (image_tensor(example_batch["rgb_crop"]),),
                "generator": (enc["latent_partial"], net.gan_condition(enc["image_feature"])), "decoder": (latent,)}
    status = {}
    for name in TRACED_MODULES:
        module = getattr(net, name)
        try:
            setattr(net, name, TracedModule(module, examples[name], name))
            status[name] = "traced"
        except Exception as e:  # noqa: BLE001 - any tracing failure leaves the eager module in place
            status[name] = f"eager ({type(e).__name__}: {e})"
            warnings.warn(f"ViHOPE inference: {name} could not be traced and runs eagerly ({type(e).__name__}: {e})",
                          RuntimeWarning, stacklevel=2)
    return status
