"""The object library of a dataset folder: per-object points for targets and losses, and symmetry.

Loaded from ``objects.npz`` + the manifest: ``target_points`` (surface + interior samples, for the
complete-shape voxels), ``model_points`` (for the ADD / ADD-S point-cloud loss) and which objects
use ADD-S (symmetric and not ``near_symmetric``: near-symmetric objects keep ADD, since their
appearance disambiguates them), and the same symmetries as rotation-matrix tables for the symmetric
rotation loss (:func:`vihope.losses.symmetric_rotation_loss`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist
import torch

from vihope.data.manifest import OBJECTS_NAME, read_manifest, read_objects
from vihope.geometry import quat_to_matrix
from vihope.symmetry import Symmetry, discrete_set, unit_axis

__all__ = ["ObjectLibrary"]


def _even_subset(points: np.ndarray, n: int) -> np.ndarray:
    if points.shape[0] <= n:
        return points
    return points[np.floor(np.arange(n) * (points.shape[0] / n)).astype(np.int64)]


@dataclass(frozen=True, eq=False)
class ObjectLibrary:
    """Per-object tensors, indexed by ``object_id``.

    Attributes:
        names: object names. symmetries: their :class:`Symmetry`.
        target_points: ``(O, Nt, 3)`` float32 object-frame surface + interior samples (m); objects
            with fewer samples are padded by repeating their first point (harmless for binning).
        model_points: ``(O, M, 3)`` float32 object-frame model points for ADD (``M`` = the
            smallest count over objects; others are evenly subsampled).
        use_add_s: ``(O,)`` bool, symmetric and not near-symmetric.
        symmetry_rotations: ``(O, K, 3, 3)`` float32 object-frame rotations ``S`` that leave each
            object unchanged (identity first, padded with identities; identity only for objects
            without symmetry or near-symmetric ones, whose flips are real errors).
        symmetry_axis: ``(O, 3)`` float32 unit axis of a continuous symmetry (zeros where none).
        has_symmetry_axis: ``(O,)`` bool, a continuous axis is used in the loss.
        label_axes: ``(O, 3)`` float32 unit object-frame normal of each object's label side
            (:func:`vihope.data.manifest.write_objects`; zeros where the folder gives none).
    """

    names: tuple[str, ...]
    symmetries: tuple[Symmetry, ...]
    target_points: torch.Tensor
    model_points: torch.Tensor
    use_add_s: torch.Tensor
    symmetry_rotations: torch.Tensor
    symmetry_axis: torch.Tensor
    has_symmetry_axis: torch.Tensor
    label_axes: torch.Tensor

    @staticmethod
    def load(root: str | os.PathLike, max_target_points: int | None = None) -> "ObjectLibrary":
        """Read ``<root>/objects.npz`` and the manifest's symmetries.

        Args:
            max_target_points: cap on surface + interior samples per object (evenly subsampled), or None.
        """
        root = Path(root)
        manifest = read_manifest(root)
        names, objs = read_objects(root / OBJECTS_NAME)
        if names != list(manifest["object_names"]):
            raise ValueError(f"{root / OBJECTS_NAME} lists objects {names}, the manifest {manifest['object_names']}")
        syms = tuple(Symmetry.from_dict(s) for s in manifest["symmetries"])
        return ObjectLibrary.from_arrays(names, syms, objs, max_target_points)

    @staticmethod
    def from_arrays(names: list[str], symmetries: tuple[Symmetry, ...], objs: list[dict[str, np.ndarray]],
                    max_target_points: int | None = None) -> "ObjectLibrary":
        """Build from ``[{surface_points, interior_points, model_points[, label_axis]}]`` per object."""
        targets = []
        for o in objs:
            t = np.concatenate([o["surface_points"], o["interior_points"]], axis=0).astype(np.float32)
            targets.append(_even_subset(t, max_target_points) if max_target_points else t)
        nt = max(t.shape[0] for t in targets)
        padded = np.stack([np.concatenate([t, np.repeat(t[:1], nt - t.shape[0], axis=0)]) for t in targets])
        m = min(o["model_points"].shape[0] for o in objs)
        model = np.stack([_even_subset(np.asarray(o["model_points"], np.float32), m) for o in objs])
        add_s = torch.tensor([s.is_symmetric and not s.near_symmetric for s in symmetries], dtype=torch.bool)
        rots, axis, has_axis = _symmetry_tables(symmetries)
        labels = np.zeros((len(objs), 3), np.float32)
        for i, o in enumerate(objs):
            if o.get("label_axis") is not None:
                labels[i] = o["label_axis"]
        return ObjectLibrary(tuple(names), tuple(symmetries), torch.from_numpy(padded), torch.from_numpy(model), add_s,
                             rots, axis, has_axis, torch.from_numpy(labels))

    def __len__(self) -> int:
        return len(self.names)

    def diameters(self) -> np.ndarray:
        """``(O,)`` float64: each object's largest distance between two of its samples (m), over the
        convex hull of :attr:`target_points` (the bounding-box diagonal where the hull is flat)."""
        out = np.zeros(len(self.names))
        for i, points in enumerate(self.target_points.numpy().astype(np.float64)):
            try:
                out[i] = float(pdist(points[ConvexHull(points).vertices]).max())
            except QhullError:                       # coplanar or too few points
                out[i] = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
        return out


def _symmetry_tables(symmetries: tuple[Symmetry, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(O, K, 3, 3)`` discrete symmetry rotations, ``(O, 3)`` axes, ``(O,)`` has-axis flags (see the class)."""
    used = [s if (s.is_symmetric and not s.near_symmetric) else None for s in symmetries]
    sets = [discrete_set(s) for s in used]                                   # (1 + K_o, 4), identity first
    k = max(len(q) for q in sets) if sets else 1
    rots = np.tile(np.eye(3, dtype=np.float32), (len(used), k, 1, 1))
    axis = np.zeros((len(used), 3), np.float32)
    for o, (s, q) in enumerate(zip(used, sets)):
        rots[o, :len(q)] = quat_to_matrix(q)
        a = unit_axis(s)
        if a is not None:
            axis[o] = a
    has_axis = torch.tensor([unit_axis(s) is not None for s in used], dtype=torch.bool)
    return torch.from_numpy(rots), torch.from_numpy(axis), has_axis
