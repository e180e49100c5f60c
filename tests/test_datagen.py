"""vihope-data generate: shards in the estimator's format, splits by seed, resume without duplicates."""

import numpy as np
import pytest

from vihope.data import read_manifest, read_shard
from vihope_env.datagen import GeneratorConfig, generate_dataset, object_seeds, plan_jobs

CFG = GeneratorConfig(objects=("gelatin_box",), train_trajectories=2, val_trajectories=1, test_trajectories=1,
                      frames_per_trajectory=4, n_steps=12, trajectories_per_shard=1, image_size=(64, 64))


def test_seeds_are_disjoint_across_splits_and_objects():
    seen = set()
    for split in ("train", "val", "test"):
        for oid in range(11):
            s = set(object_seeds(split, oid, 50).tolist())
            assert not (s & seen)
            seen |= s


def test_generate_resume_and_determinism(tmp_path):
    root = tmp_path / "ds"
    counts = generate_dataset(root, CFG, workers=1, progress=False)
    assert counts["train"] > 0 and counts["val"] > 0 and counts["test"] > 0
    manifest = read_manifest(root)
    files = sorted(s["file"] for s in manifest["shards"])
    assert files == sorted(j.file for j in plan_jobs(CFG))
    a = read_shard(root / files[0])
    assert a["rgb_crop"].shape[1:] == (64, 64, 3) and a["pose"].shape[1] == 7
    train = [read_shard(root / f) for f in files if f.startswith("train")]
    test = [read_shard(root / f) for f in files if f.startswith("test")]
    train_seeds = set(np.concatenate([t["traj_seed"] for t in train]).tolist())
    test_seeds = set(np.concatenate([t["traj_seed"] for t in test]).tolist())
    assert not (train_seeds & test_seeds)
    # A shard lost to a kill is regenerated, the others are skipped; the result is bit-identical.
    (root / files[0]).unlink()
    again = generate_dataset(root, CFG, workers=1, progress=False)
    assert again["skipped_shards"] == len(files) - 1
    b = read_shard(root / files[0])
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert np.array_equal(a[k], b[k]), k


def test_objects_carry_their_label_sides_and_older_folders_get_them_back(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    from types import SimpleNamespace

    from vihope.data.library import ObjectLibrary
    from vihope.data.manifest import OBJECTS_NAME, read_objects, write_objects
    from vihope_env.objects import default_object_names, load_object

    root = tmp_path / "ds"
    generate_dataset(root, CFG, workers=1, progress=False)
    expected = np.array([load_object(n).label_axis for n in default_object_names()], np.float32)
    assert np.allclose(ObjectLibrary.load(root).label_axes.numpy(), expected)
    names, objs = read_objects(root / OBJECTS_NAME)            # a folder written before session 36
    write_objects(root / OBJECTS_NAME, names, [SimpleNamespace(**{**o, "label_axis": None}) for o in objs])
    assert float(ObjectLibrary.load(root).label_axes.abs().sum()) == 0.0
    script = Path(__file__).resolve().parents[1] / "scripts" / "add_label_axes.py"
    done = subprocess.run([sys.executable, str(script), str(root)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and f"{len(names)} label axes" in done.stdout, done.stderr[-2000:]
    assert np.allclose(ObjectLibrary.load(root).label_axes.numpy(), expected)


def test_config_validation():
    with pytest.raises(ValueError, match="unknown"):
        GeneratorConfig(objects=("teapot",))
    with pytest.raises(ValueError, match="frames_per_trajectory"):
        GeneratorConfig(frames_per_trajectory=0)
    with pytest.raises(ValueError, match="depth_noise"):
        GeneratorConfig(depth_noise=-0.002)
    with pytest.raises(ValueError, match="depth_dropout"):
        GeneratorConfig(depth_dropout=1.5)


def test_sensor_noise_config_reaches_the_env_and_keeps_old_manifests_resumable():
    from vihope_env.datagen import _make_env

    exact = GeneratorConfig(objects=("banana",))
    noisy = GeneratorConfig(objects=("banana",), depth_noise=0.002, depth_dropout=0.01)
    assert "depth_noise" not in exact.to_dict() and "depth_dropout" not in exact.to_dict()  # as before they existed
    assert noisy.to_dict()["depth_noise"] == 0.002 and noisy.to_dict()["depth_dropout"] == 0.01
    env_exact, env_noisy = _make_env("banana", exact), _make_env("banana", noisy)
    assert env_exact is not env_noisy and _make_env("banana", exact) is env_exact
    assert env_exact.unwrapped.camera_config.depth_noise == 0.0
    assert env_noisy.unwrapped.camera_config.depth_noise == 0.002
    assert env_noisy.unwrapped.camera_config.depth_dropout == 0.01


def test_cli_writes_one_split_identical_to_the_full_datasets(tmp_path):
    """`--splits test` writes the test shards alone, byte for byte those of the full dataset (same
    seeds, same frames), and rejects a split it does not know."""
    from vihope_env.cli.data import main

    common = ["generate", "--objects", "gelatin_box", "--scale", "tiny", "--frames-per-trajectory", "2",
              "--workers", "1"]
    assert main(common + ["--out", str(tmp_path / "full")]) == 0
    assert main(common + ["--out", str(tmp_path / "test_only"), "--splits", "test"]) == 0
    full = {s["file"]: s["sha256"] for s in read_manifest(tmp_path / "full")["shards"]}
    only = {s["file"]: s["sha256"] for s in read_manifest(tmp_path / "test_only")["shards"]}
    assert only and all(f.startswith("test") for f in only)
    assert only == {f: h for f, h in full.items() if f.startswith("test")}
    with pytest.raises(SystemExit):
        main(common + ["--out", str(tmp_path / "bad"), "--splits", "tset"])


def test_cli_bad_values_give_an_error_line_and_write_nothing(tmp_path, capsys):
    """`--workers 0` and an out-of-range noise are refused with exit status 2 and a message naming
    the value, before any folder is made (no traceback, no silent serial run)."""
    from vihope_env.cli.data import main
    from vihope_env.datagen import GeneratorConfig, generate_dataset

    out = tmp_path / "never"
    assert main(["generate", "--out", str(out), "--workers", "0"]) == 2
    assert "workers must be an integer >= 1" in capsys.readouterr().err
    assert main(["generate", "--out", str(out), "--mask-noise", "-1"]) == 2
    assert "mask_noise must be in [0, 1], got -1.0" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        generate_dataset(out, GeneratorConfig(), workers=-2)
