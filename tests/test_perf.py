"""``vihope-bench perf``: every number it promises is there and positive; a missing peer is reported."""

from __future__ import annotations

from vihope_env import tactile_kernel
from vihope_env.bench.perf import run_perf


def test_perf_reports_every_rate_and_an_unavailable_peer(tmp_path):
    out = run_perf(peer_python=str(tmp_path / "no-such-python"), steps=4, repeats=1)
    for key in ("physics_tactile", "physics_tactile_32x32", "full_observation"):
        assert out[key]["steps_per_s"] > 0 and out[key]["ms_per_step"] > 0
    assert out["peer"]["available"] is False and out["peer"]["reason"]
    assert "physics_tactile_vs_peer" not in out
    assert out["tactile_backend"] == ("numba" if tactile_kernel.enabled_by_default() else "numpy")
    assert ("physics_tactile_numpy_path" in out) == tactile_kernel.enabled_by_default()
