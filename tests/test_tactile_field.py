"""The tactile lookup grid: prefilled = lazy, skipped cells read exactly what they would, no phantoms."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vihope_env.objects import load_object, object_samples
from vihope_env.tactile import TactileConfig, TactileSensor
from vihope_env.tactile_field import UNFILLED, ZERO, NearestSampleField

S = 0.002   # default sensing distance (m)


def _reference_pressure(field: NearestSampleField, q: np.ndarray) -> np.ndarray:
    """The pressure model evaluated with a k-d tree query of every point's cell centre (no grid)."""
    centres = field._centres(field.cells_of(q))
    _, nn = field.kdtree.query(centres)
    plane = field.planes[nn]
    diff = q - plane[:, :3]
    d_n = np.einsum("ij,ij->i", diff, plane[:, 3:])
    t2 = np.einsum("ij,ij->i", diff, diff) - d_n * d_n
    d = d_n.copy()
    off = t2 > field.tolerance ** 2
    d[off] = np.copysign(np.sqrt(d_n[off] ** 2 + (np.sqrt(t2[off]) - field.tolerance) ** 2), d_n[off])
    return np.clip((S - d) * (0.5 / S), 0.0, 1.0)


@pytest.fixture(scope="module", params=["mug", "gelatin_box"])
def obj(request):
    spec = load_object(request.param)
    return spec, object_samples(spec)


def _points_near_surface(samples, rng, n: int, spread: float) -> np.ndarray:
    pick = rng.choice(len(samples.surface_points), n)
    return samples.surface_points[pick] + rng.normal(scale=spread, size=(n, 3))


def test_grid_matches_reference_except_far_outside(obj):
    spec, samples = obj
    field = NearestSampleField(dataclasses.replace(samples), S)
    flood = field.index == ZERO                             # before any lookup: border + far outside
    rng = np.random.default_rng(0)
    q = np.concatenate([_points_near_surface(samples, rng, 3000, 0.002),
                        _points_near_surface(samples, rng, 3000, 0.01)])
    q = q[np.all((q > field.lo + field.cell) & (q < field.lo + (field.shape - 1) * field.cell), axis=1)]  # no border
    ids = field.nearest(q)
    ref = _reference_pressure(field, q)
    far = flood[field.cells_of(q)]
    got = np.zeros(len(q))
    sensor = TactileSensor(TactileConfig(), np.full((1, 2), 0.01))
    ok = ids >= 0
    got[ok] = sensor._pressure(q[ok], ids[ok], field)[0]
    assert ref[ok].any()
    np.testing.assert_array_equal(got[ok], ref[ok])       # looked-up cells: bit-identical
    assert (~ok & ~far).any() and (far.any() or spec.name == "gelatin_box")   # a box has almost no far outside
    dist, _ = samples.kdtree.query(q[far])
    assert np.all(dist > S + field.tolerance)              # flood-filled cells lie far from the surface ...
    assert not spec.mesh.contains(q[far]).any()            # ... and outside: true pressure 0
    assert np.all(ref[~ok & ~far] == 0.0)                  # cells skipped by the tangent-plane test read 0
    assert np.all(got[far] == 0.0)                         # no phantom contact far outside (ref may have one)


def test_far_outside_cells_are_far_and_outside(obj):
    spec, samples = obj
    field = NearestSampleField(dataclasses.replace(samples), S)
    rng = np.random.default_rng(1)
    cells = rng.choice(np.flatnonzero(field.index == ZERO), 2000)
    centres = field._centres(cells)
    inner = np.all((centres > field.lo + field.cell) & (centres < field.lo + (field.shape - 2) * field.cell), axis=1)
    dist, _ = samples.kdtree.query(centres[inner])
    assert np.all(dist > S + field.tolerance + 0.5 * np.sqrt(3.0) * field.cell)
    assert not spec.mesh.contains(centres[inner]).any()
    assert field.n_far_outside > 0


def test_prefilled_grid_reads_like_the_lazy_one(obj):
    spec, samples = obj
    lazy = dataclasses.replace(samples)
    pre = dataclasses.replace(samples)
    sensor = TactileSensor(TactileConfig(resolution=16), np.full((6, 2), 0.01))
    status = sensor.prepare(pre, outside=0.004, inside=0.002)
    assert status.startswith("filled ") and int(status.split()[1]) > 0
    rng = np.random.default_rng(2)
    for _ in range(5):
        pads = np.tile(np.eye(4), (6, 1, 1))
        pick = rng.choice(len(samples.surface_points), 6)
        for k, i in enumerate(pick):
            z = -samples.surface_normals[i]
            x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
            x /= np.linalg.norm(x)
            pads[k, :3, :3] = np.column_stack([x, np.cross(z, x), z])
            pads[k, :3, 3] = samples.surface_points[i] + rng.uniform(-0.002, 0.003) * z
        pose = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        a = sensor.measure(pads, pose, lazy, spec.radius)
        b = sensor.measure(pads, pose, pre, spec.radius)
        np.testing.assert_array_equal(a.pressure, b.pressure)
        np.testing.assert_array_equal(a.points_world, b.points_world)
        np.testing.assert_array_equal(a.contact_mask, b.contact_mask)
        assert a.n_contacts > 0


def test_prefill_fills_only_the_shell_and_rejects_bad_input(obj):
    _, samples = obj
    field = NearestSampleField(dataclasses.replace(samples), S)
    before = np.count_nonzero(field.index == UNFILLED)
    filled = field.prefill(outside=0.002, inside=0.001)
    assert 0 < filled <= before
    assert field.prefill(outside=0.002, inside=0.001) == 0     # nothing left to do in that shell
    with pytest.raises(ValueError, match="prefill distances must be finite and >= 0 m"):
        field.prefill(outside=-0.001, inside=0.001)
    with pytest.raises(ValueError, match="margin must be a positive sensing distance"):
        NearestSampleField(samples, 0.0)


def test_without_far_marking_every_cell_reads_like_the_reference(obj):
    """With the flood fill off, skipping -1 cells changes nothing anywhere (phantoms included)."""
    _, samples = obj
    field = NearestSampleField(dataclasses.replace(samples), S, mark_far_outside=False)
    assert field.n_far_outside == 0
    rng = np.random.default_rng(3)
    q = _points_near_surface(samples, rng, 4000, 0.006)
    q = q[np.all((q > field.lo + field.cell) & (q < field.lo + (field.shape - 1) * field.cell), axis=1)]
    ids = field.nearest(q)
    sensor = TactileSensor(TactileConfig(), np.full((1, 2), 0.01))
    got = np.zeros(len(q))
    ok = ids >= 0
    got[ok] = sensor._pressure(q[ok], ids[ok], field)[0]
    assert (~ok).any()
    np.testing.assert_array_equal(got, _reference_pressure(field, q))
