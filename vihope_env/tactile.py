"""Geometric tactile pads: taxel pressures and contact points from the object's surface samples.

No MuJoCo sensors: once per control step the taxel centres of every pad that can reach the object
are moved into the object frame and matched against the object's surface samples.

Pad frame (given by the hand): origin at the centre of the sensing face, +z the outward normal of
the face (from the finger toward the object), the face spans ``x in [-hx, hx]``, ``y in [-hy, hy]``.
Taxel centres are the cell centres of an ``r x r`` grid on the face; ``pressure[p, iy, ix]`` is
the taxel in row ``iy`` (along y) and column ``ix`` (along x); flat index ``p*r*r + iy*r + ix``.

Pressure model: ``d`` is the signed distance (m) of the taxel centre to the object surface
(negative inside). ``pressure = clip((s - d) / (2 s), 0, 1)`` with ``s = sensing_distance``: 0 when
the taxel is ``s`` away, 0.5 touching, 1 at ``s`` penetration. A taxel is in contact when
``pressure > threshold``; its contact point is the taxel projected onto the surface.

Signed distance from samples: with the surface sample ``p`` nearest the taxel and its outward
normal ``n``, ``d_n = (q - p) . n`` is the distance to the tangent plane. That is exact on faces but
too small beyond an edge, where the foot of the perpendicular leaves the sampled patch; so the
tangential offset ``t = |q - p - d_n n|`` beyond a tolerance ``h`` is added back:
``|d| = sqrt(d_n^2 + max(t - h, 0)^2)``, sign from ``d_n``. The contact point is the foot
``q - d_n n``, kept within the sample spacing of ``p``. The nearest sample is looked up in a
1 mm grid (:class:`vihope_env.tactile_field.NearestSampleField`, filled lazily or ahead of time by
:meth:`TactileSensor.prepare`) instead of a k-d tree query per taxel, and taxels in cells that
read 0 (far outside, or beyond ``s`` in front of the tangent plane) are skipped; ``h`` is the
sample spacing plus the cell half-diagonal (about 2.5 mm with 20,000 samples on the mustard
bottle), so taxels up to ``h`` beyond a convex edge read as if the face went on.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vihope_env import tactile_kernel
from vihope_env.fastgeom import pose_matrix
from vihope_env.tactile_cache import INSIDE, prefill_cached
from vihope_env.tactile_field import NearestSampleField, cached_field, field_for

if TYPE_CHECKING:
    from vihope_env.objects.samples import ObjectSamples

__all__ = ["TactileConfig", "TactileReading", "TactileSensor", "taxel_grid"]

_KERNEL_ERRORS = {
    tactile_kernel.NONFINITE_PADS: "pad poses must be finite; got NaN or inf in the pad positions or rotations",
    tactile_kernel.NONFINITE_POSE: "object_pose_world must be a finite (7,) pose (position m + wxyz quaternion), "
                                   "got NaN or inf",
    tactile_kernel.ZERO_QUATERNION: "pose quaternion has zero or non-finite norm; expected a unit (w, x, y, z) "
                                    "quaternion",
}
_NO_CAMERA = np.zeros((3, 4))

MAX_RESOLUTION = 32


@dataclass(frozen=True)
class TactileConfig:
    """Tactile pad settings.

    Attributes:
        resolution: taxels per side, ``r`` in 1..32 (an ``r x r`` grid per pad).
        threshold: pressure above which a taxel counts as in contact, in [0, 1).
        sensing_distance: m, > 0; the distance over which pressure ramps from 0 to 0.5 (touch).
    """

    resolution: int = 8
    threshold: float = 0.2
    sensing_distance: float = 0.002

    def __post_init__(self) -> None:
        r = self.resolution
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 1 <= r <= MAX_RESOLUTION:
            raise ValueError(f"TactileConfig.resolution must be an integer in [1, {MAX_RESOLUTION}], got {r!r}")
        t = self.threshold
        if not isinstance(t, (int, float)) or not math.isfinite(t) or not 0.0 <= t < 1.0:
            raise ValueError(f"TactileConfig.threshold must be a pressure in [0, 1), got {t!r}")
        s = self.sensing_distance
        if not isinstance(s, (int, float)) or not math.isfinite(s) or s <= 0.0:
            raise ValueError(f"TactileConfig.sensing_distance must be a positive distance in metres, got {s!r}")


@dataclass(frozen=True, eq=False)
class TactileReading:
    """One reading of all pads.

    Attributes:
        pressure: ``(P, r, r)`` float32 in [0, 1].
        points_world: ``(P*r*r, 3)`` float32 world positions (m) of the contact points (the taxel
            projected onto the object surface) where ``contact_mask``; zeros elsewhere.
        contact_mask: ``(P*r*r,)`` bool, ``pressure > threshold``.
        points_camera: ``(P*r*r, 3)`` float32, the contact points in the frame ``measure`` was given
            (``camera_from_world``), zeros elsewhere; None when none was given.
    """

    pressure: np.ndarray
    points_world: np.ndarray
    contact_mask: np.ndarray
    points_camera: np.ndarray | None = None

    @property
    def n_contacts(self) -> int:
        """Number of taxels in contact."""
        return int(np.count_nonzero(self.contact_mask))

    @property
    def contact_points(self) -> np.ndarray:
        """``(n_contacts, 3)`` float32 world positions of the taxels in contact."""
        return self.points_world[self.contact_mask]


def taxel_grid(half_sizes: np.ndarray, resolution: int) -> np.ndarray:
    """Taxel centres ``(P, r*r, 3)`` in each pad frame (z = 0) for half sizes ``(P, 2)`` (m)."""
    u = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0  # cell centres in [-1, 1]
    gy, gx = np.meshgrid(u, u, indexing="ij")
    unit = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    return unit[None] * np.concatenate([half_sizes, np.ones((len(half_sizes), 1))], axis=1)[:, None, :]


class TactileSensor:
    """Geometric tactile pads (see the module docstring for frames and the pressure model).

    Example:
        >>> sensor = TactileSensor(TactileConfig(resolution=8), np.full((12, 2), 0.01))
        >>> reading = sensor.measure(pad_poses, object_pose, object_samples(spec), spec.radius)
    """

    def __init__(self, config: TactileConfig, pad_half_sizes: np.ndarray, compiled: bool | None = None) -> None:
        half = np.asarray(pad_half_sizes, dtype=np.float64)
        if half.ndim != 2 or half.shape[1] != 2 or half.shape[0] < 1:
            raise ValueError(f"pad_half_sizes must have shape (P, 2) with P >= 1, got {half.shape}")
        if not np.all(np.isfinite(half)) or np.any(half <= 0):
            raise ValueError(f"pad_half_sizes must be positive finite half-widths in metres, got {half.tolist()}")
        self.config = config
        self.half_sizes = half
        self.n_pads = half.shape[0]
        self.taxels_local = taxel_grid(half, config.resolution)           # (P, n, 3)
        self.pad_radius = np.linalg.norm(half, axis=1)                      # (P,)
        self.n_taxels = config.resolution ** 2
        if compiled and not tactile_kernel.AVAILABLE:
            raise ValueError("compiled=True needs numba, which cannot be imported here; pip install numba, "
                             "or pass compiled=None/False for the numpy path")
        self.compiled = tactile_kernel.enabled_by_default() if compiled is None else bool(compiled)
        self._last_field: tuple["ObjectSamples", NearestSampleField] | None = None

    def prepare(self, samples: "ObjectSamples", outside: float | None = None, inside: float = INSIDE,
                cache: bool = True) -> str:
        """Fill the lookup grid of ``samples`` ahead of time (readings do not change, only when the
        k-d tree queries are paid).

        Args:
            outside, inside: the shell around the surface (m) to fill; ``outside=None`` = every cell a
                taxel can read a non-zero pressure from (the grid's ``nonzero_reach``).
            cache: with ``outside=None``, load/store the filled grid in the disk cache
                (:mod:`vihope_env.tactile_cache`).
        Returns:
            "loaded", "built", "built, not cached", or "filled N cells" for an explicit shell.
        """
        field = field_for(samples, margin=self.config.sensing_distance)
        if outside is None and cache:
            return prefill_cached(field, inside)
        outside = field.nonzero_reach if outside is None else outside
        return f"filled {field.prefill(outside, inside)} cells"

    def measure(self, pad_poses_world: np.ndarray, object_pose_world: np.ndarray,
                samples: "ObjectSamples", object_radius: float,
                camera_from_world: np.ndarray | None = None) -> TactileReading:
        """Pressures and contact points of all pads.

        Args:
            pad_poses_world: ``(P, 4, 4)`` pad-to-world transforms.
            object_pose_world: ``(7,)`` object pose in the world (position m + wxyz quaternion).
            samples: the object's surface samples (object frame) with their k-d tree.
            object_radius: m, bounding-sphere radius of the object about its origin; pads whose
                bounding sphere cannot reach it are skipped (zeros).
            camera_from_world: optional ``(4, 4)`` transform; the reading then also carries the
                contact points in that frame (``points_camera``).
        Raises:
            ValueError: wrong shapes or non-finite poses.
        """
        pads = np.asarray(pad_poses_world, dtype=np.float64)
        if pads.shape != (self.n_pads, 4, 4) or not np.isfinite(pads).all():
            raise ValueError(f"pad_poses_world must be finite with shape ({self.n_pads}, 4, 4), got {pads.shape}")
        return self.measure_sites(np.ascontiguousarray(pads[:, :3, 3]), pads[:, :3, :3].reshape(self.n_pads, 9),
                                  np.arange(self.n_pads, dtype=np.int64), object_pose_world, samples,
                                  object_radius, camera_from_world)

    def measure_sites(self, site_xpos: np.ndarray, site_xmat: np.ndarray, pad_rows: np.ndarray,
                      object_pose_world: np.ndarray, samples: "ObjectSamples", object_radius: float,
                      camera_from_world: np.ndarray | None = None) -> TactileReading:
        """:meth:`measure` with the pad poses given as MuJoCo gives site poses, without copies.

        Args:
            site_xpos, site_xmat: ``(S, 3)`` positions (m) and ``(S, 9)`` row-major rotation
                matrices (site-to-world), e.g. ``data.site_xpos`` and ``data.site_xmat``.
            pad_rows: ``(P,)`` int, the row of each pad (``PAD_NAMES`` order) in them.
            object_pose_world, samples, object_radius, camera_from_world: as :meth:`measure`.
        Raises:
            ValueError: wrong shapes or non-finite poses.
        """
        rows = np.asarray(pad_rows, dtype=np.int64)
        if rows.shape != (self.n_pads,) or site_xpos.ndim != 2 or site_xpos.shape[1:] != (3,) \
                or site_xmat.shape != (site_xpos.shape[0], 9) or rows.min() < 0 or rows.max() >= site_xpos.shape[0]:
            raise ValueError(f"expected site_xpos (S, 3), site_xmat (S, 9) and {self.n_pads} pad rows in [0, S); "
                             f"got {site_xpos.shape}, {site_xmat.shape} and rows {rows.tolist()}")
        pose = np.asarray(object_pose_world, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f"object_pose_world must be a finite (7,) pose (position m + wxyz quaternion), "
                             f"got shape {pose.shape}")
        cam = None if camera_from_world is None else np.asarray(camera_from_world, dtype=np.float64)
        if cam is not None and (cam.shape != (4, 4) or not np.isfinite(cam).all()):
            raise ValueError(f"camera_from_world must be a finite (4, 4) transform, got shape {cam.shape}")
        if self.compiled:
            return self._measure_compiled(site_xpos, site_xmat, rows, pose, samples, float(object_radius), cam)
        pads = np.zeros((self.n_pads, 4, 4))
        pads[:, :3, :3] = site_xmat[rows].reshape(-1, 3, 3)
        pads[:, :3, 3] = site_xpos[rows]
        pads[:, 3, 3] = 1.0
        if not np.isfinite(pads).all():
            raise ValueError(f"pad_poses_world must be finite with shape ({self.n_pads}, 4, 4), got non-finite values")
        if not np.isfinite(pose).all():
            raise ValueError(f"object_pose_world must be a finite (7,) pose (position m + wxyz quaternion), "
                             f"got {pose.tolist()}")
        reading = self._measure_numpy(pads, pose_matrix(pose), samples, float(object_radius))
        if cam is None:
            return reading
        pts = np.zeros(reading.points_world.shape, np.float32)
        contact = reading.contact_mask
        if contact.any():   # only the taxels in contact are moved to the camera frame
            sel = reading.points_world[contact].astype(np.float64)
            pts[contact] = (sel @ cam[:3, :3].T + cam[:3, 3]).astype(np.float32)
        return dataclasses.replace(reading, points_camera=pts)

    def _holds_field(self, samples: "ObjectSamples") -> bool:
        """Whether the kept lookup grid is that of ``samples``."""
        return self._last_field is not None and self._last_field[0] is samples

    def _field(self, samples: "ObjectSamples") -> NearestSampleField:
        """The lookup grid of ``samples`` (the last one is kept: the env reads one object at a time)."""
        if not self._holds_field(samples):
            self._last_field = (samples, field_for(samples, margin=self.config.sensing_distance))
        return self._last_field[1]

    def _measure_numpy(self, pads: np.ndarray, obj: np.ndarray, samples: "ObjectSamples",
                       object_radius: float) -> TactileReading:
        """The numpy path: pads ``(P, 4, 4)`` and object ``(4, 4)`` world poses, both finite."""
        r, n = self.config.resolution, self.n_taxels
        pressure = np.zeros((self.n_pads, n), dtype=np.float32)
        points = np.zeros((self.n_pads * n, 3), dtype=np.float32)
        contact = np.zeros(self.n_pads * n, dtype=bool)
        active = np.flatnonzero(self._pads_in_reach(pads[:, :3, 3], obj[:3, 3], object_radius))
        if active.size:
            rot_wo, t_wo = obj[:3, :3], obj[:3, 3]
            rot = rot_wo.T @ pads[active, :3, :3]                                   # R_wo^T R_pad
            off = (pads[active, :3, 3] - t_wo) @ rot_wo                             # R_wo^T (t_pad - t_wo)
            q = (self.taxels_local[active] @ rot.transpose(0, 2, 1) + off[:, None]).reshape(-1, 3)
            field = self._field(samples)
            ids = field.nearest(q)
            rows = np.flatnonzero(ids >= 0)   # the others read exactly 0 (see tactile_field)
            if rows.size:
                if rows.size < ids.size:
                    q, ids = q[rows], ids[rows]
                p_sel, d_n, t2, plane = self._pressure(q, ids, field)
                p_sel = p_sel.astype(np.float32)
                if active.size < self.n_pads:
                    rows = (active[:, None] * n + np.arange(n)[None]).reshape(-1)[rows]
                pressure.reshape(-1)[rows] = p_sel
                hit = p_sel > self.config.threshold   # on the stored float32 values: mask and pressure agree
                if hit.any():
                    foot = field.project(q[hit], d_n[hit], t2[hit], plane[hit])
                    rows = rows[hit]
                    points[rows] = foot @ rot_wo.T + t_wo
                    contact[rows] = True
        return TactileReading(pressure=pressure.reshape(self.n_pads, r, r), points_world=points,
                              contact_mask=contact)

    def _pads_in_reach(self, pad_pos: np.ndarray, obj_pos: np.ndarray, object_radius: float) -> np.ndarray:
        """``(P,)`` bool: the pads (centres ``(P, 3)``) whose bounding sphere can reach the object's
        bounding sphere about ``obj_pos (3,)`` (the same test as :func:`tactile_kernel.taxel_cells`)."""
        gap = pad_pos - obj_pos
        dist = np.sqrt(np.add.reduce(gap * gap, axis=1))   # = np.linalg.norm(axis=1)
        return dist <= object_radius + self.pad_radius + self.config.sensing_distance

    def _any_pad_reaches(self, pad_pos: np.ndarray, pose: np.ndarray, object_radius: float) -> bool:
        """Whether a pad can reach the object; True for non-finite poses, for the kernel to report them."""
        if not (np.isfinite(pad_pos).all() and np.isfinite(pose[:3]).all()):
            return True
        return bool(self._pads_in_reach(pad_pos, pose[:3], object_radius).any())

    def _zero_reading(self, with_camera: bool) -> TactileReading:
        """A reading of no pressure anywhere."""
        r, total = self.config.resolution, self.n_pads * self.n_taxels
        return TactileReading(pressure=np.zeros((self.n_pads, r, r), np.float32),
                              points_world=np.zeros((total, 3), np.float32), contact_mask=np.zeros(total, bool),
                              points_camera=np.zeros((total, 3), np.float32) if with_camera else None)

    def _measure_compiled(self, site_xpos: np.ndarray, site_xmat: np.ndarray, rows: np.ndarray, pose: np.ndarray,
                          samples: "ObjectSamples", object_radius: float, cam: np.ndarray | None) -> TactileReading:
        """The numba path of :meth:`measure_sites` (:mod:`vihope_env.tactile_kernel`)."""
        cfg, n = self.config, self.n_taxels
        # no grid is built for an object no pad reaches (the cache is asked only when the object changed)
        if not self._holds_field(samples) and cached_field(samples, cfg.sensing_distance) is None \
                and not self._any_pad_reaches(site_xpos[rows], pose, object_radius):
            return self._zero_reading(cam is not None)
        field = self._field(samples)
        status, q, flat, vals, active, rot, pos = tactile_kernel.taxel_cells(
            self.taxels_local, site_xpos, site_xmat, rows, self.pad_radius, pose, object_radius,
            cfg.sensing_distance, field.lo, field.inv_cell, field.hi_index, field.strides, field.index)
        if status < 0:
            raise ValueError(_KERNEL_ERRORS[status])
        if status > 0:
            vals = field.resolve(flat, vals)
        pressure = np.zeros(self.n_pads * n, dtype=np.float32)
        points = np.zeros((self.n_pads * n, 3), dtype=np.float32)
        contact = np.zeros(self.n_pads * n, dtype=bool)
        points_cam = np.zeros((0 if cam is None else self.n_pads * n, 3), dtype=np.float32)
        if active.size:
            tactile_kernel.taxel_readings(q, vals, active, n, field.planes, field.tolerance, field.spacing,
                                          cfg.sensing_distance, float(cfg.threshold), rot, pos, pressure, points,
                                          contact, _NO_CAMERA if cam is None else cam[:3], points_cam)
        r = cfg.resolution
        return TactileReading(pressure=pressure.reshape(self.n_pads, r, r), points_world=points, contact_mask=contact,
                              points_camera=None if cam is None else points_cam)

    def _pressure(self, q: np.ndarray, ids: np.ndarray, field: NearestSampleField
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pressures ``(N,)`` of object-frame taxels ``(N, 3)`` whose cells hold samples ``ids`` (N,)
        (>= 0), with what projecting them needs: tangent-plane distances ``(N,)``, squared
        tangential offsets ``(N,)`` and planes ``(N, 6)`` (nearest sample point, outward normal)."""
        s = self.config.sensing_distance
        plane = np.take(field.planes, ids, axis=0)
        diff = q - plane[:, :3]
        d_n = np.einsum("ij,ij->i", diff, plane[:, 3:])
        t2 = np.einsum("ij,ij->i", diff, diff) - d_n * d_n
        d = d_n.copy()
        off_patch = np.nonzero(t2 > field.tolerance ** 2)[0]
        if off_patch.size:
            excess = np.sqrt(t2[off_patch]) - field.tolerance
            d[off_patch] = np.copysign(np.sqrt(d_n[off_patch] ** 2 + excess * excess), d_n[off_patch])
        pressure = np.clip((s - d) * (0.5 / s), 0.0, 1.0)
        return pressure, d_n, t2, plane


def _benchmark(resolutions: tuple[int, ...] = (4, 8, 32), n_pads: int = 12,
               repeats: int = 200) -> dict[int, tuple[float, float]]:
    """(median, first-call) ms per ``measure`` with ``n_pads`` pads pressed onto the mustard bottle."""
    from vihope_env.objects import load_object, object_samples

    spec = load_object("mustard_bottle")
    samples = object_samples(spec)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(samples.surface_points), n_pads, replace=False)
    pads = np.tile(np.eye(4), (n_pads, 1, 1))
    for k, i in enumerate(pick):
        z = -samples.surface_normals[i]
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        pads[k, :3, :3] = np.column_stack([x, np.cross(z, x), z])
        pads[k, :3, 3] = samples.surface_points[i] - 0.0005 * z
    pose = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    out = {}
    for r in resolutions:
        sensor = TactileSensor(TactileConfig(resolution=r), np.full((n_pads, 2), 0.01))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sensor.measure(pads, pose, samples, spec.radius)
            times.append(time.perf_counter() - t0)
        out[r] = (1e3 * float(np.median(times)), 1e3 * times[0])
    return out


if __name__ == "__main__":
    for res, (median_ms, first_ms) in _benchmark().items():
        print(f"12 pads at {res}x{res} on mustard_bottle: median {median_ms:.3f} ms per measure() "
              f"(first call, filling the grid: {first_ms:.2f} ms)")
