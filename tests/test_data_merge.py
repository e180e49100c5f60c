"""Merging dataset folders: same samples as one folder, refusals that name the problem, atomic output."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from vihope.data.dataset import VisuoTactileDataset
from vihope.data.manifest import DatasetWriter, read_manifest
from vihope.data.merge import data_seed, merge_datasets
from vihope.data.synthetic import make_synthetic_dataset
from vihope.preprocess import PreprocessConfig


@pytest.fixture(scope="module")
def whole(tmp_path_factory) -> Path:
    return make_synthetic_dataset(tmp_path_factory.mktemp("whole"), {"train": 2, "val": 1, "test": 1},
                                  frames_per_trajectory=3)


def _subset(whole: Path, dst: Path, keep) -> Path:
    """A copy of ``whole`` that lists only the shards ``keep(entry)`` accepts (the others are deleted)."""
    shutil.copytree(whole, dst)
    manifest = read_manifest(dst)
    kept = [e for e in manifest["shards"] if keep(e)]
    for e in manifest["shards"]:
        if e not in kept:
            (dst / e["file"]).unlink()
    (dst / "manifest.json").write_text(json.dumps({**manifest, "shards": kept}))
    return dst


def _halves(whole: Path, tmp: Path) -> tuple[Path, Path]:
    """Source A: every val/test shard and the first object's train shard; source B: the other train shards."""
    first = lambda e: e["split"] != "train" or e["object_ids"] == [0]  # noqa: E731
    a = _subset(whole, tmp / "a", first)
    b = _subset(whole, tmp / "b", lambda e: not first(e))
    return a, b


def _rows(ds: VisuoTactileDataset) -> dict[tuple[int, int], np.ndarray]:
    seeds, frames = ds.data["traj_seed"].numpy(), ds.data["frame_index"].numpy()
    pose = ds.data["pose"].numpy()
    return {(int(s), int(f)): pose[i] for i, (s, f) in enumerate(zip(seeds, frames))}


def test_merge_gives_the_samples_of_one_folder(whole: Path, tmp_path: Path) -> None:
    a, b = _halves(whole, tmp_path)
    counts = merge_datasets(tmp_path / "merged", [a, b])
    merged = tmp_path / "merged"
    for split in ("train", "val", "test"):
        ref = VisuoTactileDataset(whole, split)
        got = VisuoTactileDataset(merged, split)
        assert counts[split] == ref.n_loaded and len(got) == len(ref)
        ref_rows, got_rows = _rows(ref), _rows(got)
        assert ref_rows.keys() == got_rows.keys()
        for key, pose in ref_rows.items():
            np.testing.assert_array_equal(got_rows[key], pose)
    manifest = read_manifest(merged)
    assert [m["path"] for m in manifest["generator_config"]["merged_from"]] == [str(a.resolve()), str(b.resolve())]
    assert sorted(e["file"] for e in manifest["shards"] if e["split"] == "train") == [
        f"train_{i:05d}.npz" for i in range(sum(e["split"] == "train" for e in manifest["shards"]))]


def test_merged_folder_refuses_a_resumed_generation(whole: Path, tmp_path: Path) -> None:
    a, b = _halves(whole, tmp_path)
    merge_datasets(tmp_path / "merged", [a, b])
    original = read_manifest(whole)
    with pytest.raises(ValueError, match="another generator_config"):
        DatasetWriter(tmp_path / "merged", original["object_names"], original["symmetries"], None,
                      original["generator_config"], PreprocessConfig.from_dict(original["preprocess_config"]))


def test_merge_refuses_duplicate_and_leaking_seeds(whole: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="trajectory seed .* is in both"):
        merge_datasets(tmp_path / "dup", [whole, _subset(whole, tmp_path / "copy", lambda e: True)])
    leak = _subset(whole, tmp_path / "leak", lambda e: e["split"] == "test")
    manifest = read_manifest(leak)
    for e in manifest["shards"]:
        e["split"] = "train"  # the test trajectories, listed as train
    (leak / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="share .* trajectory seeds"):
        merge_datasets(tmp_path / "leaked", [whole, leak])
    assert not (tmp_path / "dup" / "manifest.json").exists()


def test_merge_refuses_other_objects_a_bad_shard_and_a_used_output(whole: Path, tmp_path: Path) -> None:
    a, b = _halves(whole, tmp_path)
    other = make_synthetic_dataset(tmp_path / "other", {"train": 1, "val": 1, "test": 1}, frames_per_trajectory=2,
                                   seed=5)
    with pytest.raises(ValueError, match="object_names|symmetries|objects.npz"):
        merge_datasets(tmp_path / "m1", [a, other])
    with pytest.raises(ValueError, match="at least two"):
        merge_datasets(tmp_path / "m2", [a])
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("x")
    with pytest.raises(FileExistsError, match="not empty"):
        merge_datasets(tmp_path / "used", [a, b])
    with pytest.raises(ValueError, match="one of the sources"):
        merge_datasets(a, [a, b])
    victim = b / read_manifest(b)["shards"][0]["file"]
    victim.write_bytes(victim.read_bytes()[:-10])
    with pytest.raises(ValueError, match="does not match its checksum"):
        merge_datasets(tmp_path / "m3", [a, b])
    assert not (tmp_path / "m3" / "manifest.json").exists()


def test_cli_merge(whole: Path, tmp_path: Path, capsys) -> None:
    from vihope_env.cli.data import main

    a, b = _halves(whole, tmp_path)
    assert main(["merge", "--out", str(tmp_path / "m"), str(a), str(b)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["train"] == len(VisuoTactileDataset(whole, "train"))
    assert main(["merge", "--out", str(tmp_path / "m"), str(a), str(b)]) == 2
    assert "not empty" in capsys.readouterr().err


def test_data_seed_of_a_merged_folder(whole: Path, tmp_path: Path) -> None:
    a, b = _halves(whole, tmp_path)
    merge_datasets(tmp_path / "merged", [a, b])
    seed = read_manifest(whole)["generator_config"]["seed"]
    assert data_seed(read_manifest(whole)["generator_config"]) == seed
    assert data_seed(read_manifest(tmp_path / "merged")["generator_config"]) == [seed, seed]
    assert data_seed({}) is None


def test_merge_copies_where_hard_links_are_impossible(whole: Path, tmp_path: Path, monkeypatch) -> None:
    import os

    a, b = _halves(whole, tmp_path)

    def no_links(src, dst):
        raise OSError("cross-device link")

    monkeypatch.setattr(os, "link", no_links)
    merge_datasets(tmp_path / "copied", [a, b])
    merged = tmp_path / "copied"
    files = [merged / e["file"] for e in read_manifest(merged)["shards"]] + [merged / "objects.npz"]
    assert all(f.stat().st_nlink == 1 for f in files)                      # copies, not links
    assert not list(merged.glob(".*.tmp"))
    assert len(VisuoTactileDataset(merged, "train")) == len(VisuoTactileDataset(whole, "train"))
