"""Provenance of a benchmark run: per-stream frame digests and the runtime stack."""

import dataclasses

import numpy as np

from vihope_env.bench.provenance import SIMD_FLAGS, provenance_markdown, runtime_info, trajectory_digests
from vihope_env.bench.rollout import record_trajectories
from vihope_env.bench.suite import load_suite

SUITE = """
name = "digest"
description = "test"
objects = ["banana"]
trajectories_per_object = 2
steps = 6
image_size = [48, 48]
tactile_resolutions = [4]
tactile_point_budgets = []
occlusion_bins = [0.0, 1.0]
time_series_trajectories = 0
loop_rate_steps = 0

[[methods]]
name = "oracle"
kind = "oracle"
"""


def _record(tmp_path):
    path = tmp_path / "digest.toml"
    path.write_text(SUITE)
    return record_trajectories(load_suite(str(path)), 4)


def test_same_seeds_give_the_same_digests_and_each_stream_is_told_apart(tmp_path):
    first, second = _record(tmp_path), _record(tmp_path)
    d = trajectory_digests(first)
    assert set(d) == {"truth", "rgb", "depth", "mask", "tactile"}
    assert all(len(v) == 16 and int(v, 16) >= 0 for v in d.values())
    assert trajectory_digests(second) == d                      # the simulator is deterministic

    frame = first[0].frames[3]
    rgb = frame.rgb.copy()
    rgb[0, 0, 0] ^= 1                                           # one bit of one pixel
    first[0].frames[3] = dataclasses.replace(frame, rgb=rgb)
    changed = trajectory_digests(first)
    assert changed["rgb"] != d["rgb"]
    assert {k: v for k, v in changed.items() if k != "rgb"} == {k: v for k, v in d.items() if k != "rgb"}

    second[1].poses = second[1].poses + np.array([1e-12, 0, 0, 0, 0, 0, 0])
    moved = trajectory_digests(second)
    assert moved["truth"] != d["truth"] and moved["depth"] == d["depth"]
    assert trajectory_digests(second[:1]) != trajectory_digests(second)   # a trajectory fewer


def test_runtime_info_names_the_stack():
    import mujoco

    info = runtime_info(gl=False)
    assert info["packages"]["numpy"] == np.__version__
    assert info["packages"]["mujoco"] == mujoco.__version__
    assert "gl" not in info
    assert isinstance(info["cpu"]["model"], str) and info["cpu"]["model"]
    assert info["cpu"]["simd"] is None or set(info["cpu"]["simd"]) <= set(SIMD_FLAGS)
    assert info["cpu"]["cores"] >= 1 and isinstance(info["cpu"]["torch_capability"], str)


def test_report_lines_show_digests_and_a_gl_failure():
    rt = runtime_info(gl=False)
    rt["gl"] = {"error": "RuntimeError: no display"}
    lines = "\n".join(provenance_markdown({"frames": {"truth": "0" * 16, "rgb": "ab" * 8}, "runtime": rt}))
    assert "## Provenance" in lines and "truth `0000000000000000`" in lines and "rgb `abababababababab`" in lines
    assert "RuntimeError: no display" in lines and f"numpy {np.__version__}" in lines
    assert f"{rt['cpu']['cores']} cores, torch kernels {rt['cpu']['torch_capability']}" in lines
    # a results file written before the core count and torch kernels were recorded still reports
    old = {**rt, "cpu": {"model": "Old CPU", "simd": ["avx2"]}}
    old_lines = "\n".join(provenance_markdown({"frames": {"truth": "0" * 16}, "runtime": old}))
    assert "CPU: Old CPU (avx2); GL:" in old_lines
