"""Median wall time (us) of one ``PoseFilter.update`` of the ``vihope`` on ``PYTHONPATH``.

A fixed synthetic stream (400 frames: a slow turn, 2 mm / ~1 deg noise, 15% half-turn flips), the
refiner's face-consensus filter file. Pair two checkouts by alternating runs, e.g.::

    git worktree add /tmp/base <commit>
    for i in 1 2 3 4 5; do for t in /tmp/base .; do
        echo "$t $(PYTHONPATH=$t python scripts/filter_update_speed.py)"; done; done
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from vihope.filter import PoseFilter, load_filter_config
from vihope.frame import PoseEstimate

FILTER_FILE = Path(__file__).resolve().parents[1] / "assets" / "filter" / "pose_filter_refine.json"


def synthetic_stream(n: int = 400, seed: int = 0) -> list[PoseEstimate]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        q = np.array([1.0, 0.01 * i, 0.002 * i, 0.0]) + rng.normal(0.0, 0.02, 4)
        if rng.random() < 0.15:
            q = np.array([-q[1], q[0], q[3], -q[2]])         # q * (0, 1, 0, 0): a half-turn about x
        out.append(PoseEstimate(np.array([0.0, 0.0, 0.3]) + rng.normal(0.0, 0.002, 3), q / np.linalg.norm(q),
                                valid=True, reason="", latency_ms=0.0))
    return out


def main() -> int:
    flt = PoseFilter(None, load_filter_config(sys.argv[1] if len(sys.argv) > 1 else FILTER_FILE, dt=0.04))
    times = []
    for est in synthetic_stream():
        t0 = time.perf_counter()
        flt.update(est)
        times.append(time.perf_counter() - t0)
    print(f"{np.median(times[20:]) * 1e6:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
