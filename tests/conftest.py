"""Shared pytest setup: headless GL before mujoco is imported, the --runslow flag, and a small synthetic dataset."""

import pytest

from vihope_env.gl_backend import ensure_gl_backend

ensure_gl_backend()


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory):
    """A small synthetic dataset (3 train, 1 val, 1 test trajectories of 4 frames an object), built once
    per session. Read-only: a test that damages a dataset copies it first."""
    from vihope.data.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("syn"), {"train": 3, "val": 1, "test": 1},
                                  frames_per_trajectory=4)


@pytest.fixture(scope="session")
def tiny_grid_checkpoint(synthetic_root, tmp_path_factory):
    """A tiny grid-head ViHOPE (256 rotations) trained for one epoch on the synthetic data: its
    ``model.pt``. Read-only (shared by the probe and mode-chooser tests)."""
    from vihope.cli.train import main as train_main

    out = tmp_path_factory.mktemp("grid")
    assert train_main(["--data", str(synthetic_root), "--preset", "tiny", "--ae-epochs", "0", "--gan-epochs", "0",
                       "--pose-epochs", "1", "--e2e-epochs", "0", "--samples-per-epoch", "16", "--no-progress",
                       "--out", str(out / "r"), "--rotation-bins", "256", "--head-hidden", "64,32"]) == 0
    return out / "r" / "model.pt"
