"""Per-frame tables held as frozen dataclasses of tensors and arrays (the chooser's and the refiner's
inputs, the cached pose-head inputs): :class:`RowTable` gives them ``len`` and ``concat``."""

from __future__ import annotations

from dataclasses import fields
from typing import Sequence, TypeVar

import numpy as np
import torch

__all__ = ["concat_rows", "RowTable"]

T = TypeVar("T")


def concat_rows(cls: type[T], parts: Sequence[T]) -> T:
    """A ``cls`` holding the rows of ``parts`` in order: each field, a tensor or an array with frames
    along its first axis, concatenated."""
    if not parts:
        raise ValueError(f"concat_rows needs at least one {cls.__name__}, got none")
    return cls(**{f.name: (torch.cat if isinstance(getattr(parts[0], f.name), torch.Tensor) else np.concatenate)(
        [getattr(p, f.name) for p in parts]) for f in fields(cls)})


class RowTable:
    """Mixin for a frozen dataclass whose fields are tensors or arrays with frames along their first
    axis: ``len`` is the first field's frame count, :meth:`concat` joins tables row-wise (:func:`concat_rows`)."""

    def __len__(self) -> int:
        return int(getattr(self, fields(self)[0].name).shape[0])

    @classmethod
    def concat(cls, parts: Sequence) -> "RowTable":
        """The rows of several tables of this class, in order."""
        return concat_rows(cls, parts)
