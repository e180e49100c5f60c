"""The shared on-disk store of head-feature caches (``vihope-train --feature-cache-dir``): a second
run of the same snapshot reads the first one's caches and trains exactly as without the store; the
key follows every frozen weight but not the heads; a damaged file is recomputed."""

import pytest
import torch

from vihope.data.dataset import VisuoTactileDataset
from vihope.models import ModelConfig, build_model
from vihope.train import TrainConfig, Trainer
from vihope.train.cache_store import cached_features, feature_cache_key
from vihope.train.feature_cache import head_feature_cache


@pytest.fixture(scope="module")
def snapshot(synthetic_root, tmp_path_factory):
    """A short run's autoencoder snapshot, which the refit-like runs below start from."""
    out = tmp_path_factory.mktemp("snap") / "run"
    tc = TrainConfig(ae_epochs=1, gan_epochs=0, pose_epochs=0, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8)
    Trainer(ModelConfig(), tc, synthetic_root, out, progress=False, threads=1).run()
    return out / "stage_ae.pt"


def _heads_run(synthetic_root, snapshot, out, seed, store=None):
    tc = TrainConfig(ae_epochs=0, gan_epochs=0, pose_epochs=2, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8, seed=seed)
    trainer = Trainer(ModelConfig(), tc, synthetic_root, out, progress=False, threads=1, init_from=snapshot,
                      feature_cache_dir=store)
    trainer.run()
    return trainer


def test_a_second_run_reads_the_store_and_trains_as_without_it(synthetic_root, snapshot, tmp_path):
    store = tmp_path / "store"
    _heads_run(synthetic_root, snapshot, tmp_path / "s1", seed=1, store=store)
    files = sorted(store.glob("*.pt"))
    assert len(files) == 2                                   # the train split's cache and validation's
    stamps = [f.stat().st_mtime_ns for f in files]
    with_store = _heads_run(synthetic_root, snapshot, tmp_path / "s2", seed=2, store=store)
    assert sorted(store.glob("*.pt")) == files and [f.stat().st_mtime_ns for f in files] == stamps   # read, not rewritten
    plain = _heads_run(synthetic_root, snapshot, tmp_path / "s2_plain", seed=2)
    for (k, a), b in zip(plain.model.state_dict().items(), with_store.model.state_dict().values()):
        assert torch.equal(a, b), k
    assert [r["loss"] for r in plain.history] == [r["loss"] for r in with_store.history]


def test_the_key_follows_frozen_weights_and_data_not_the_heads(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    config = ModelConfig()
    model = build_model(config, seed=0)
    key = feature_cache_key(model, config, ds, None)
    assert key == feature_cache_key(build_model(config, seed=0), config, ds, None)
    with torch.no_grad():
        next(model.heads.parameters()).add_(1.0)
    assert feature_cache_key(model, config, ds, None) == key             # the stage re-trains the heads
    with torch.no_grad():
        next(model.encoder.parameters()).add_(1e-3)
    changed = feature_cache_key(model, config, ds, None)
    assert changed != key
    assert feature_cache_key(model, config, ds, 4) != changed             # a prefix of the split
    assert feature_cache_key(model, config, VisuoTactileDataset(synthetic_root, "val"), None) != changed
    assert feature_cache_key(model, config, ds.evenly_spaced(5), None) != changed


def test_a_damaged_cache_file_is_recomputed_with_a_warning(synthetic_root, tmp_path):
    ds = VisuoTactileDataset(synthetic_root, "val")
    model = build_model(ModelConfig(), seed=0)
    compute = lambda: head_feature_cache(model, ds)  # noqa: E731
    first = cached_features(tmp_path, "k", compute)
    path = tmp_path / "k.pt"
    path.write_bytes(path.read_bytes()[:-10])                              # a torn or damaged file
    with pytest.warns(UserWarning, match="unreadable"):
        again = cached_features(tmp_path, "k", compute)
    torch.testing.assert_close(again.features, first.features)
    torch.testing.assert_close(cached_features(tmp_path, "k", compute).features, first.features)   # rewritten whole
    assert cached_features(None, "k", compute).features.shape == first.features.shape
