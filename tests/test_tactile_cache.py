"""The disk cache of prefilled tactile grids: built once, loaded after, same readings, never trusted blindly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vihope_env.objects import load_object, object_samples
from vihope_env.tactile import TactileConfig, TactileSensor
from vihope_env.tactile_cache import prefill_cached
from vihope_env.tactile_field import UNFILLED, NearestSampleField, field_for

S = TactileConfig().sensing_distance


@pytest.fixture(scope="module")
def tuna():
    spec = load_object("tuna_fish_can")
    return spec, object_samples(spec)


def _pressed_pads(samples, rng, n=6):
    pads = np.tile(np.eye(4), (n, 1, 1))
    for k, i in enumerate(rng.choice(len(samples.surface_points), n)):
        z = -samples.surface_normals[i]
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        pads[k, :3, :3] = np.column_stack([x, np.cross(z, x), z])
        pads[k, :3, 3] = samples.surface_points[i] + rng.uniform(-0.006, 0.004) * z
    return pads


def test_built_then_loaded_and_reads_like_lazy(tuna, tmp_path):
    spec, samples = tuna
    built = NearestSampleField(samples, S)
    assert prefill_cached(built, folder=tmp_path) == "built"
    assert len(list(tmp_path.glob("tactile_grid_*.npz"))) == 1
    assert not list(tmp_path.glob("*.tmp"))
    loaded = NearestSampleField(samples, S)
    assert prefill_cached(loaded, folder=tmp_path) == "loaded"
    np.testing.assert_array_equal(built.index, loaded.index)
    assert np.count_nonzero(built.index == UNFILLED) < built.index.size // 2

    lazy, pre = dataclasses.replace(samples), dataclasses.replace(samples)
    sensor = TactileSensor(TactileConfig(resolution=16), np.full((6, 2), 0.01))
    assert sensor.prepare(pre, cache=True) in ("built", "loaded")   # the user cache folder
    before = field_for(pre, S).index.copy()
    rng = np.random.default_rng(0)
    pose = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    for _ in range(4):
        pads = _pressed_pads(samples, rng)
        a, b = sensor.measure(pads, pose, lazy, spec.radius), sensor.measure(pads, pose, pre, spec.radius)
        np.testing.assert_array_equal(a.pressure, b.pressure)
        np.testing.assert_array_equal(a.points_world, b.points_world)
        assert a.n_contacts > 0
    # every cell those pads (up to 6 mm inside, 4 mm outside) reached was filled ahead of time
    np.testing.assert_array_equal(field_for(pre, S).index, before)


def test_corrupt_or_foreign_files_are_rebuilt(tuna, tmp_path):
    _, samples = tuna
    assert prefill_cached(NearestSampleField(samples, S), folder=tmp_path) == "built"
    path = next(tmp_path.glob("tactile_grid_*.npz"))
    good = NearestSampleField(samples, S)
    prefill_cached(good, folder=tmp_path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])          # a truncated file
    again = NearestSampleField(samples, S)
    assert prefill_cached(again, folder=tmp_path) == "built"
    np.testing.assert_array_equal(again.index, good.index)
    np.savez_compressed(path, index=np.full(good.index.shape, 10 ** 6, np.int32))  # indices out of range
    third = NearestSampleField(samples, S)
    assert prefill_cached(third, folder=tmp_path) == "built"
    np.testing.assert_array_equal(third.index, good.index)


def test_unwritable_folder_still_fills(tuna, tmp_path):
    _, samples = tuna
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder would be")
    field = NearestSampleField(samples, S)
    assert prefill_cached(field, folder=blocker / "cache") == "built, not cached"
    assert np.count_nonzero(field.index == UNFILLED) < field.index.size // 2
