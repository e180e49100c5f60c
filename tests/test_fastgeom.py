"""The per-step pose helpers match ``vihope.geometry`` bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from vihope.geometry import pose_to_matrix, quat_canonical
from vihope_env.fastgeom import canonical_quat, pose_matrix


def test_bit_identical_to_vihope_geometry():
    rng = np.random.default_rng(0)
    for _ in range(5000):
        q = rng.normal(size=4) * rng.uniform(0.1, 3.0)
        pose = np.r_[rng.normal(size=3), q]
        np.testing.assert_array_equal(canonical_quat(q), quat_canonical(q))
        np.testing.assert_array_equal(pose_matrix(pose), pose_to_matrix(pose))
    assert canonical_quat(np.array([-1.0, 0.0, 0.0, 0.0]))[0] == 1.0


@pytest.mark.parametrize("bad", [np.zeros(4), np.array([np.nan, 0.0, 0.0, 1.0])])
def test_degenerate_quaternion_raises(bad):
    with pytest.raises(ValueError, match="zero or non-finite norm"):
        canonical_quat(bad)
    with pytest.raises(ValueError, match="zero or non-finite norm"):
        pose_matrix(np.r_[0.0, 0.0, 0.0, bad])
