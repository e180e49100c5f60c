"""Per-frame tables held as frozen dataclasses of tensors and arrays (the chooser's and the refiner's inputs)."""

from __future__ import annotations

from dataclasses import fields
from typing import Sequence, TypeVar

import numpy as np
import torch

__all__ = ["concat_rows"]

T = TypeVar("T")


def concat_rows(cls: type[T], parts: Sequence[T]) -> T:
    """A ``cls`` holding the rows of ``parts`` in order: each field, a tensor or an array with frames
    along its first axis, concatenated."""
    if not parts:
        raise ValueError(f"concat_rows needs at least one {cls.__name__}, got none")
    return cls(**{f.name: (torch.cat if isinstance(getattr(parts[0], f.name), torch.Tensor) else np.concatenate)(
        [getattr(p, f.name) for p in parts]) for f in fields(cls)})
