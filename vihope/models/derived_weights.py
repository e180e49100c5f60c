"""Inference-only tensors derived from a module's weights, rebuilt whenever those weights change.

The mode chooser's packed members (:mod:`vihope.models.sparse_members`) and the label-side CNNs
folded into one grouped network (:func:`vihope.models.label_side.fused_crop_cnns`) are built from
a module's parameters and buffers once, then reused call after call. They must follow the module
through a checkpoint load (``load_state_dict`` copies in place), a fit, an in-place edit, a
replaced sub-module or buffer, and a move to another device or dtype (``Module.to`` swaps
``param.data``). :class:`DerivedWeights` keys its value on every parameter and buffer: the tensor
object, its storage address, its in-place version counter, its dtype and device. It holds the
tensors it keyed on, so their storage cannot be freed and reused at the same address unnoticed.

That check walks the module's parameters on every call (about 0.7 ms a batch-1 estimate for the
chooser and its CNNs). An inference-only copy calls :meth:`DerivedWeights.freeze` instead: the value
is built once and kept for good, as :meth:`vihope.models.head_ensemble.PoseHeadEnsemble.freeze` keeps
the heads' (:func:`vihope.models.fusion.inference_copy`).
"""

from __future__ import annotations

from typing import Callable, Generic, TypeVar

import torch
from torch import nn

__all__ = ["DerivedWeights"]

T = TypeVar("T")


def _state(t: torch.Tensor) -> tuple:
    return t.data_ptr(), t._version, t.dtype, t.device


class DerivedWeights(Generic[T]):
    """``build(module)``, cached until a parameter or buffer of ``module`` changes (module docstring).

    ``build`` should be a module-level function, so that the owner stays picklable.
    """

    def __init__(self, build: Callable[[nn.Module], T]) -> None:
        self.build = build
        self._tensors: list[torch.Tensor] = []
        self._states: list[tuple] = []
        self._value: T | None = None
        self._frozen = False

    def freeze(self, module: nn.Module) -> None:
        """Build the value for ``module``'s weights now and return it from every later :meth:`get`,
        without checking the weights again (later changes to them are not seen)."""
        self._frozen = False
        self.get(module)
        self._frozen = True

    def get(self, module: nn.Module) -> T:
        """The value for ``module``'s current weights (built now if they changed since the last call;
        the frozen value after :meth:`freeze`)."""
        if self._frozen:
            return self._value
        tensors = [*module.parameters(), *module.buffers()]
        if (self._value is None or len(tensors) != len(self._tensors)
                or any(a is not b for a, b in zip(tensors, self._tensors))
                or any(_state(t) != s for t, s in zip(tensors, self._states))):
            with torch.no_grad():
                self._value = self.build(module)
            self._tensors, self._states = tensors, [_state(t) for t in tensors]
        return self._value
