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
