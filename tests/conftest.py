"""Shared pytest setup: headless GL before mujoco is imported, and the --runslow flag."""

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
