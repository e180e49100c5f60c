"""Dataset format: shards (atomic, checksummed), manifest resume, the torch Dataset, splits."""

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import vihope
from vihope.data import DatasetWriter, read_manifest, read_shard, shard_file_name, write_shard
from vihope.data.dataset import VisuoTactileDataset
from vihope.data.splits import check_disjoint_seeds, held_out_object_split, trajectory_seeds
from vihope.data.synthetic import synthetic_objects
from vihope.geometry import transform_points
from vihope.models.inputs import MIN_POINTS
from vihope.preprocess import PreprocessConfig
from vihope.voxels import VoxelConfig, voxelize

PC = PreprocessConfig(crop_size=16, max_depth_points=32, max_tactile_points=8)


def _arrays(n: int = 4, split: str = "train", seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    pose = np.tile([0.0, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0], (n, 1))
    return {"rgb_crop": rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8),
            "depth_points": rng.normal(size=(n, 32, 3)).astype(np.float32), "depth_count": np.full(n, 32, np.int32),
            "tactile_points": rng.normal(size=(n, 8, 3)).astype(np.float32), "tactile_count": np.full(n, 3, np.int32),
            "crop_box": np.tile(np.array([0, 0, 16, 16], np.int32), (n, 1)),
            "K": np.tile(np.eye(3, dtype=np.float32), (n, 1, 1)), "pose": pose,
            "object_id": np.zeros(n, np.int32), "occlusion": np.zeros(n, np.float32),
            "n_tactile": np.full(n, 3, np.int32), "traj_seed": np.arange(n, dtype=np.int64) + seed * 100,
            "frame_index": np.arange(n, dtype=np.int32), "split": split}


def test_shard_round_trip_and_extra_keys(tmp_path):
    arrays = _arrays()
    arrays["wrist_pose"] = np.ones((4, 7))
    write_shard(tmp_path / "a.npz", arrays)
    back = read_shard(tmp_path / "a.npz")
    assert back["split"] == "train"
    for k, v in arrays.items():
        if k != "split":
            np.testing.assert_array_equal(back[k], v)
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize("mutate, match", [
    (lambda a: a.pop("pose"), "missing keys"),
    (lambda a: a.update(split="holdout"), "split"),
    (lambda a: a.update(object_id=np.zeros(3, np.int32)), "same number of samples"),
    (lambda a: a.update(pose=np.zeros((4, 6))), "pose"),
    (lambda a: a.update(depth_count=np.full(4, 99, np.int32)), "depth_count"),
])
def test_shard_validation(tmp_path, mutate, match):
    arrays = _arrays()
    mutate(arrays)
    with pytest.raises(ValueError, match=match):
        write_shard(tmp_path / "a.npz", arrays)


def test_corrupted_and_truncated_shards_raise(tmp_path):
    path = tmp_path / "a.npz"
    write_shard(path, _arrays())
    raw = bytearray(path.read_bytes())
    (tmp_path / "trunc.npz").write_bytes(bytes(raw[: len(raw) // 2]))
    with pytest.raises(ValueError, match="truncated or corrupted"):
        read_shard(tmp_path / "trunc.npz")
    raw[len(raw) // 3] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="corrupt|checksum"):
        read_shard(tmp_path / "flip.npz")
    with pytest.raises(FileNotFoundError):
        read_shard(tmp_path / "missing.npz")


def test_killed_write_leaves_no_readable_shard(tmp_path):
    """SIGKILL a process in the middle of writing a large shard: the destination never half-exists."""
    path = tmp_path / "big.npz"
    script = textwrap.dedent(f"""
        import numpy as np, sys
        sys.path.insert(0, {str(Path(vihope.__file__).resolve().parents[1])!r})
        from vihope.data import write_shard
        n = 3000
        rng = np.random.default_rng(0)
        a = dict(rgb_crop=rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
                 depth_points=rng.normal(size=(n, 64, 3)).astype(np.float32), depth_count=np.full(n, 64, np.int32),
                 tactile_points=np.zeros((n, 4, 3), np.float32), tactile_count=np.zeros(n, np.int32),
                 crop_box=np.zeros((n, 4), np.int32), K=np.zeros((n, 3, 3), np.float32), pose=np.zeros((n, 7)),
                 object_id=np.zeros(n, np.int32), occlusion=np.zeros(n, np.float32), n_tactile=np.zeros(n, np.int32),
                 traj_seed=np.zeros(n, np.int64), frame_index=np.zeros(n, np.int32), split="train")
        print("ready", flush=True)
        write_shard({str(path)!r}, a)
        print("done", flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    deadline = time.monotonic() + 30.0      # kill once the write has begun (its temp file exists), not
    while (time.monotonic() < deadline and not path.exists()   # after a fixed delay: a busy machine
           and not list(tmp_path.glob(".big.npz.*.tmp"))):     # may not have started writing by then
        time.sleep(0.002)
    proc.kill()
    proc.wait()
    if path.exists():  # the write finished before the kill: then it must be complete
        assert read_shard(path)["rgb_crop"].shape[0] == 3000
    else:
        leftovers = list(tmp_path.glob(".big.npz.*.tmp"))
        assert leftovers, "the killed writer should have left only its hidden temp file"
        writer = DatasetWriter(tmp_path / "ds", ["a"], [{}], [synthetic_objects()[0]], {}, PC)
        stale = tmp_path / "ds" / f".train_00000.npz.{proc.pid}.tmp"
        leftovers[0].rename(stale)
        assert not writer.is_complete("train_00000.npz")
        assert writer.remove_stale_temp_files() == [stale] and not stale.exists()


def test_writer_resume_and_config_check(tmp_path):
    obj = synthetic_objects()[:1]
    args = (["box"], [obj[0].symmetry], obj, {"seed": 1}, PC)
    w = DatasetWriter(tmp_path, *args)
    w.write_shard(shard_file_name("train", 0), _arrays(seed=0))
    w.write_shard(shard_file_name("val", 1), _arrays(split="val", seed=1))
    w.write_shard(shard_file_name("train", 0), _arrays(seed=0))      # rewrite: no duplicate entry
    w2 = DatasetWriter(tmp_path, *args)                                # a resumed generator
    assert w2.is_complete("train_00000.npz") and w2.is_complete("val_00001.npz")
    assert len(w2.complete_shards()) == 2
    write_shard(tmp_path / "train_00002.npz", _arrays(seed=2))          # written but never listed
    assert not w2.is_complete("train_00002.npz")
    (tmp_path / "val_00001.npz").write_bytes(b"garbage")
    assert not w2.is_complete("val_00001.npz")
    with pytest.raises(ValueError, match="generator_config"):
        DatasetWriter(tmp_path, ["box"], [obj[0].symmetry], obj, {"seed": 2}, PC)
    with pytest.raises(ValueError, match="PreprocessConfig"):
        w2.write_shard("train_00003.npz", {**_arrays(), "rgb_crop": np.zeros((4, 8, 8, 3), np.uint8)})
    with pytest.raises(ValueError, match="object_id"):
        w2.write_shard("train_00003.npz", {**_arrays(), "object_id": np.ones(4, np.int32)})
    assert read_manifest(tmp_path)["format_version"] == 1


def test_manifest_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format_version": 99}))
    with pytest.raises(ValueError, match="format_version"):
        read_manifest(tmp_path)


def test_dataset_loads_split_with_targets(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    assert len(ds) == 3 * 3 * 4 - ds.n_dropped and ds.object_names == ["box", "cylinder", "flat_box"]
    b = ds.batch([0, 5])
    assert b["rgb_crop"].shape == (2, 32, 32, 3) and b["complete_voxels"].shape == (2, 32, 32, 32)
    assert b["complete_voxels"].dtype == torch.bool
    item = ds[5]
    assert item["pose"].shape == (7,)
    # V^c = the object's samples moved by the true pose, normalised by the partial cloud, binned.
    i = 3
    s = ds[i]
    obj = synthetic_objects()[int(s["object_id"])]
    cam = transform_points(s["pose"].numpy(), np.concatenate([obj.surface_points, obj.interior_points]))
    expect = voxelize((cam - s["mu"].numpy()) / float(s["sigma"]), 32, VoxelConfig().extent)
    got = s["complete_voxels"].numpy()
    assert (got ^ expect).sum() <= 0.01 * expect.sum()                # float32 vs float64 binning
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_dataset_options(synthetic_root):
    held_train, held_test = held_out_object_split(["box", "cylinder", "flat_box"], ["cylinder"])
    assert held_train == [0, 2] and held_test == [1]
    ds = VisuoTactileDataset(synthetic_root, "test", objects=["cylinder"], compute_targets=False)
    assert set(ds.data["object_id"].tolist()) == {1} and not ds.has_targets
    lim = VisuoTactileDataset(synthetic_root, "test", tactile_limit=3, compute_targets=False)
    assert int(lim.data["tactile_count"].max()) <= 3
    vis = VisuoTactileDataset(synthetic_root, "test", use_tactile=False, compute_targets=False)
    full = VisuoTactileDataset(synthetic_root, "test", compute_targets=False)
    assert not torch.allclose(vis.data["mu"], full.data["mu"])
    with pytest.raises(ValueError, match="unknown object"):
        VisuoTactileDataset(synthetic_root, "test", objects=["teapot"])
    with pytest.raises(ValueError, match="split"):
        VisuoTactileDataset(synthetic_root, "holdout")


def test_splits_disjoint_by_seed(synthetic_root, tmp_path):
    tr, va = trajectory_seeds("train", 5), trajectory_seeds("val", 5)
    assert not set(tr) & set(va)
    with pytest.raises(ValueError, match="share"):
        check_disjoint_seeds({"train": tr, "val": tr[:2]})
    m = read_manifest(synthetic_root)
    seeds = {s: {x for e in m["shards"] if e["split"] == s for x in e["traj_seeds"]} for s in ("train", "val", "test")}
    assert not (seeds["train"] & seeds["val"]) and not (seeds["train"] & seeds["test"])
    # A dataset whose splits share a seed is refused.
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(synthetic_root, bad)
    m["shards"][0]["traj_seeds"].append(next(iter(seeds["test"])))
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match="trajectory seeds"):
        VisuoTactileDataset(bad, "train")


def test_evenly_spaced_view_covers_every_object(tmp_path):
    from vihope.data.synthetic import make_synthetic_dataset
    root = make_synthetic_dataset(tmp_path / "syn", {"train": 2, "val": 2, "test": 1}, frames_per_trajectory=3)
    ds = VisuoTactileDataset(root, "val")
    n = len(ds) // 3
    first = set(ds.batch(np.arange(n))["object_id"].tolist())
    view = ds.evenly_spaced(n)
    assert len(view) == n and set(view.batch(np.arange(n))["object_id"].tolist()) == set(ds.data["object_id"].tolist())
    assert len(first) < len(set(ds.data["object_id"].tolist()))      # the first n are not representative
    idx = np.floor(np.arange(n) * (len(ds) / n)).astype(int)
    b, w = view.batch(np.arange(n)), ds.batch(idx)
    for k in ("pose", "object_id", "complete_voxels"):
        assert torch.equal(b[k], w[k]), k
    assert ds.evenly_spaced(None) is ds and ds.evenly_spaced(10 ** 6) is ds
    with pytest.raises(ValueError, match="n must be"):
        ds.evenly_spaced(0)


def test_dataset_rows_are_the_shards_usable_rows_in_manifest_order(synthetic_root, tmp_path):
    # Loading filters each shard as it is read and copies it into place: the result is the shards'
    # own rows, in the manifest's order, less exactly the samples with too few points.
    import shutil
    root = tmp_path / "sparse"
    shutil.copytree(synthetic_root, root)
    m = read_manifest(root)
    files = [e["file"] for e in m["shards"] if e["split"] == "train"]
    first = {k: v for k, v in read_shard(root / files[1]).items() if k != "split"}
    first["depth_count"][:2] = 0                                      # two samples lose their depth points
    first["tactile_count"][1:3] = MIN_POINTS - 1                       # one of them its tactile points too
    write_shard(root / files[1], {**first, "split": "train"})
    ds = VisuoTactileDataset(root, "train", compute_targets=False)
    shards = [read_shard(root / f) for f in files]
    rows = {k: np.concatenate([s[k] for s in shards]) for k in ("pose", "depth_count", "tactile_count", "traj_seed")}
    usable = rows["depth_count"] + rows["tactile_count"] >= MIN_POINTS
    assert ds.n_loaded == len(usable) and ds.n_dropped == int((~usable).sum()) == 1
    for key in ("pose", "traj_seed", "tactile_count"):
        np.testing.assert_array_equal(ds.data[key].numpy(), rows[key][usable])


def test_dataset_refuses_a_manifest_that_undercounts_its_shards(synthetic_root, tmp_path):
    import shutil
    bad = tmp_path / "undercounted"
    shutil.copytree(synthetic_root, bad)
    m = read_manifest(bad)
    m["shards"][0]["count"] = 1
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match="more samples than the manifest.s counts"):
        VisuoTactileDataset(bad, "train", compute_targets=False)
    del m["shards"][0]["count"]
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match="no sample count"):
        VisuoTactileDataset(bad, "train", compute_targets=False)
