"""Splits by trajectory seed (never by frame) and held-out-object splits.

The generator draws the trajectories of each split from a disjoint seed range:
``trajectory_seeds("val", 20)`` never overlaps ``trajectory_seeds("train", n)`` for any ``n`` below
:data:`SEED_STRIDE`. :func:`check_disjoint_seeds` verifies a dataset folder.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from vihope.data.shards import SPLITS

__all__ = ["SEED_STRIDE", "trajectory_seeds", "check_disjoint_seeds", "resolve_object_ids",
           "held_out_object_split"]

#: Seeds of split ``k`` (train=0, val=1, test=2) lie in ``[base + k*SEED_STRIDE, base + (k+1)*SEED_STRIDE)``.
SEED_STRIDE = 1_000_000


def trajectory_seeds(split: str, count: int, base_seed: int = 0) -> np.ndarray:
    """``(count,)`` int64 trajectory seeds of ``split``, disjoint from every other split's."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if not 0 <= count <= SEED_STRIDE:
        raise ValueError(f"count must be in [0, {SEED_STRIDE}], got {count}")
    start = int(base_seed) + SPLITS.index(split) * SEED_STRIDE
    return np.arange(start, start + count, dtype=np.int64)


def check_disjoint_seeds(seeds_by_split: dict[str, np.ndarray]) -> None:
    """Raise ``ValueError`` when two splits share a trajectory seed."""
    names = list(seeds_by_split)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            shared = np.intersect1d(seeds_by_split[a], seeds_by_split[b])
            if shared.size:
                raise ValueError(f"splits {a!r} and {b!r} share {shared.size} trajectory seeds "
                                 f"(e.g. {shared[:5].tolist()}); splits must come from disjoint seed ranges "
                                 "(use vihope.data.splits.trajectory_seeds)")


def resolve_object_ids(object_names: Sequence[str], objects: Iterable[str | int] | None) -> list[int]:
    """Object ids for a list of names and/or ids (None = all); unknown names raise ``ValueError``."""
    if objects is None:
        return list(range(len(object_names)))
    ids = []
    for o in objects:
        if isinstance(o, (int, np.integer)) and not isinstance(o, bool):
            if not 0 <= int(o) < len(object_names):
                raise ValueError(f"object id {o} out of range [0, {len(object_names)})")
            ids.append(int(o))
        elif isinstance(o, str) and o in object_names:
            ids.append(list(object_names).index(o))
        else:
            raise ValueError(f"unknown object {o!r}; the dataset has {list(object_names)}")
    return sorted(set(ids))


def held_out_object_split(object_names: Sequence[str], held_out: Iterable[str | int]) -> tuple[list[int], list[int]]:
    """``(train_object_ids, held_out_object_ids)``: train on the others, test on ``held_out``."""
    test = resolve_object_ids(object_names, held_out)
    if not test:
        raise ValueError("held_out must name at least one object")
    train = [i for i in range(len(object_names)) if i not in test]
    if not train:
        raise ValueError("held_out names every object; leave at least one for training")
    return train, test
