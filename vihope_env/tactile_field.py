"""The nearest-surface-sample lookup grid behind the tactile pads (see :mod:`vihope_env.tactile`).

A k-d tree query costs a few microseconds per point on the target machines, too slow for 12 pads
of up to 32 x 32 taxels per control step; a grid lookup is a few arithmetic operations. Each cell
of a 1 mm grid over the object's bounding box holds the index of the surface sample nearest to
the cell *centre* (a k-d tree query, done once per cell and kept), so results never depend on the
order of queries. Cells are filled lazily on first use, or ahead of time by :meth:`prefill` for a
shell around the surface.

Cell values: ``>= 0`` a sample index; ``-1`` "pressure is exactly 0 anywhere in this cell": the
outermost layer of the grid (points outside the grid are clamped onto it), cells lying entirely
more than ``sensing_distance`` outside their sample's tangent plane (found when filled), and cells
far outside the object (found at construction by a distance transform and a flood fill from the
grid's border, see :meth:`NearestSampleField._mark_far_outside`); ``-2`` not filled yet. The sensor
skips ``-1`` cells. For the first two kinds that changes no reading; for the third it removes the
phantom contacts the per-cell tangent plane could give there (a point centimetres outside, just
behind the plane of a face beyond its edge, read as pressed in), and the k-d tree queries.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vihope_env.objects.samples import ObjectSamples

__all__ = ["NearestSampleField", "cached_field", "field_for", "sample_spacing"]

UNFILLED = -2
ZERO = -1
# Safety margin (m) of the "pressure is exactly 0" test, far above float64 rounding (~1e-17 m).
_ZERO_MARGIN = 1e-7


class NearestSampleField:
    """Lazily filled grid of "nearest surface sample to the cell centre" over the object's bounding box.

    The nearest sample to the cell centre may differ from the one nearest the taxel; on a face that
    changes nothing (the distance is taken to the sample's tangent plane), elsewhere it is covered
    by ``tolerance`` = sample spacing + cell half-diagonal.

    Args:
        samples: the object's surface samples (object frame, m) with their k-d tree.
        margin: the sensing distance ``s`` (m, > 0): the grid reaches ``s`` plus two cells beyond
            the samples' bounding box; cells more than ``s`` outside their tangent plane read 0.
        cell: cell edge (m); grown if the grid would exceed ``max_cells``.
        mark_far_outside: classify the cells far outside the object at construction (False: every
            cell is looked up in the k-d tree when first used, phantoms included, as before).
    """

    def __init__(self, samples: "ObjectSamples", margin: float, cell: float = 0.001,
                 max_cells: int = 4_000_000, mark_far_outside: bool = True) -> None:
        if not np.isfinite(margin) or margin <= 0:
            raise ValueError(f"margin must be a positive sensing distance in metres, got {margin!r}")
        pts = samples.surface_points
        pad = margin + 2.0 * cell
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        cell = max(cell, float(np.cbrt(np.prod(hi - lo) / max_cells)))
        self.cell = cell
        self.margin = float(margin)
        self.lo = lo
        self.inv_cell = 1.0 / cell
        self.shape = np.ceil((hi - lo) / cell).astype(np.int64) + 1
        self.hi_index = self.shape - 1
        self.strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1], dtype=np.int64)
        index = np.full(tuple(self.shape), UNFILLED, dtype=np.int32)
        index[[0, -1], :, :] = ZERO
        index[:, [0, -1], :] = ZERO
        index[:, :, [0, -1]] = ZERO
        self.index = index.reshape(-1)
        self.kdtree = samples.kdtree
        self.planes = np.concatenate([samples.surface_points, samples.surface_normals], axis=1)
        self.spacing = sample_spacing(samples)
        self.tolerance = self.spacing + 0.5 * np.sqrt(3.0) * cell
        self.far_distance = self.margin + self.tolerance + np.sqrt(3.0) * cell + _ZERO_MARGIN
        #: Outside the surface, every cell farther than this (m) from the samples reads 0 or is marked
        #: so: :meth:`prefill` to this distance fills every cell a taxel outside can read from (the
        #: far-outside marking, which bounds distances from cell centres, leaves up to two cells).
        self.nonzero_reach = self.far_distance + 2.0 * cell
        self.n_far_outside = self._mark_far_outside() if mark_far_outside else 0

    def _mark_far_outside(self) -> int:
        """Set to -1 every cell farther than ``far_distance`` from all samples that lies outside the
        object (connected to the grid's border through such cells); returns how many.

        A cell centre is at least its distance to the nearest sample-holding cell's centre (exact
        Euclidean distance transform) minus a half-diagonal from every sample, and any point of the
        cell one more half-diagonal less: every point of a far cell is more than ``margin +
        tolerance`` from the surface and outside it, so its true pressure is 0. The per-cell
        tangent plane can disagree there (a point centimetres outside, just behind the plane of a
        face beyond its edge, reads as pressed in: a phantom contact); the flood fill gives the
        true 0 and saves the k-d tree query.
        """
        from scipy import ndimage

        far = self._sample_cell_distance() > self.far_distance
        labels, n_labels = ndimage.label(far)
        touches_border = np.zeros(n_labels + 1, dtype=bool)
        for face in (labels[[0, -1]], labels[:, [0, -1]], labels[:, :, [0, -1]]):
            touches_border[face.ravel()] = True
        touches_border[0] = False                      # label 0: not far
        outside = touches_border[labels].reshape(-1)
        self.index[outside] = ZERO
        return int(np.count_nonzero(outside))

    def cells_of(self, q: np.ndarray) -> np.ndarray:
        """Flat cell index ``(N,)`` of object-frame points ``(N, 3)`` (clamped onto the grid)."""
        ijk = ((q - self.lo) * self.inv_cell).astype(np.int64)
        np.maximum(ijk, 0, out=ijk)
        np.minimum(ijk, self.hi_index, out=ijk)
        return ijk @ self.strides

    def nearest(self, q: np.ndarray) -> np.ndarray:
        """Cell value ``(N,)`` of each point: its cell centre's nearest sample, or -1 (pressure 0)."""
        flat = self.cells_of(q)
        return self.resolve(flat, np.take(self.index, flat))

    def resolve(self, flat: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """Cell values ``(N,)`` of cells ``flat (N,)`` read as ``vals``, with unfilled cells filled first."""
        if (vals == UNFILLED).any():
            self._fill(np.unique(flat[vals == UNFILLED]))
            vals = np.take(self.index, flat)
        return vals

    def prefill(self, outside: float, inside: float) -> int:
        """Fill every unfilled cell whose centre lies within ``outside`` (m) outside or ``inside`` (m)
        inside the surface (as measured to the nearest sample); returns the number of cells filled.

        Each cell gets the value a lazy lookup would give, so readings do not change, only when the
        cost is paid (about 1 s per 300,000 cells on a 2-core machine).
        """
        if not (np.isfinite(outside) and np.isfinite(inside)) or outside < 0 or inside < 0:
            raise ValueError(f"prefill distances must be finite and >= 0 m, got outside={outside!r}, "
                             f"inside={inside!r}")
        reach = max(outside, inside)
        todo = np.flatnonzero(self.index == UNFILLED)   # candidates: distance to the samples >= edt - hd
        todo = todo[self._sample_cell_distance().reshape(-1)[todo] <= reach + 0.5 * np.sqrt(3.0) * self.cell]
        if todo.size == 0:
            return 0
        centres = self._centres(todo)
        dist, nn = self.kdtree.query(centres, k=1, distance_upper_bound=reach, workers=-1)
        found = np.isfinite(dist)
        todo, centres, nn = todo[found], centres[found], nn[found]
        side = np.einsum("ij,ij->i", centres - self.planes[nn, :3], self.planes[nn, 3:])
        keep = np.where(side >= 0.0, dist[found] <= outside, dist[found] <= inside)
        self._store(todo[keep], centres[keep], nn[keep])
        return int(np.count_nonzero(keep))

    def project(self, q: np.ndarray, d_n: np.ndarray, t2: np.ndarray, plane: np.ndarray) -> np.ndarray:
        """Surface points ``(N, 3)``: ``q`` dropped onto its nearest sample's tangent plane, kept
        within the sample spacing of that sample (``d_n``, ``t2``, ``plane`` from the pressure step)."""
        foot = q - d_n[:, None] * plane[:, 3:]
        far = np.nonzero(t2 > self.spacing ** 2)[0]
        if far.size:
            p = plane[far, :3]
            foot[far] = p + (foot[far] - p) * (self.spacing / np.sqrt(t2[far]))[:, None]
        return foot

    # ----- filling ------------------------------------------------------------------------------
    def _sample_cell_distance(self) -> np.ndarray:
        """Grid-shaped distance (m) from each cell centre to the nearest sample-holding cell's centre."""
        from scipy import ndimage

        empty = np.ones(tuple(self.shape), dtype=bool)
        empty.reshape(-1)[self.cells_of(self.planes[:, :3])] = False
        return ndimage.distance_transform_edt(empty, sampling=self.cell)

    def _centres(self, flat: np.ndarray) -> np.ndarray:
        cells = np.stack(np.unravel_index(flat, tuple(self.shape)), axis=1)
        return self.lo + (cells + 0.5) * self.cell

    def _fill(self, flat: np.ndarray) -> None:
        """k-d tree queries of the cell centres ``flat``: first bounded (cheap near the surface),
        then unbounded for the cells with no sample within the bound."""
        centres = self._centres(flat)
        bound = self.far_distance + self.cell
        dist, nn = self.kdtree.query(centres, k=1, distance_upper_bound=bound)
        far = np.flatnonzero(~np.isfinite(dist))
        if far.size:
            _, nn[far] = self.kdtree.query(centres[far], k=1)
        self._store(flat, centres, nn)

    def _store(self, flat: np.ndarray, centres: np.ndarray, nn: np.ndarray) -> None:
        """Write ``nn`` into the cells, or -1 where every point of the cell is provably more than
        ``margin`` outside the sample's tangent plane (then the pressure is exactly 0 whatever the
        tangential offset: ``d >= d_n >= s``)."""
        normals = self.planes[nn, 3:]
        lowest = np.einsum("ij,ij->i", centres - self.planes[nn, :3], normals) \
            - 0.5 * self.cell * np.abs(normals).sum(axis=1)
        self.index[flat] = np.where(lowest >= self.margin + _ZERO_MARGIN, ZERO, nn).astype(np.int32)


_FIELDS: "weakref.WeakKeyDictionary[object, dict[float, NearestSampleField]]" = weakref.WeakKeyDictionary()
_SPACING: "weakref.WeakKeyDictionary[object, float]" = weakref.WeakKeyDictionary()


def field_for(samples: "ObjectSamples", margin: float) -> NearestSampleField:
    """The (cached) nearest-sample field of ``samples`` covering ``margin`` around the bounding box."""
    per = _FIELDS.setdefault(samples, {})
    if margin not in per:
        per[margin] = NearestSampleField(samples, margin)
    return per[margin]


def cached_field(samples: "ObjectSamples", margin: float) -> NearestSampleField | None:
    """The field :func:`field_for` has built for ``samples`` and ``margin``, or None (nothing is built)."""
    per = _FIELDS.get(samples)
    return None if per is None else per.get(margin)


def sample_spacing(samples: "ObjectSamples") -> float:
    """Typical distance ``h`` (m) from a surface point to its nearest sample: ~1.2 / sqrt(sample density).

    Estimated from the median nearest-neighbour distance ``m`` of the samples (for area-uniform
    samples ``m ~ 0.47 / sqrt(density)``), cached per samples object.
    """
    if samples not in _SPACING:
        pts = samples.surface_points
        sub = pts[:: max(1, len(pts) // 500)]
        dist, _ = samples.kdtree.query(sub, k=2)
        _SPACING[samples] = float(2.55 * np.median(dist[:, 1]))
    return _SPACING[samples]
