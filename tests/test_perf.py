"""``vihope-bench perf``: every number it promises is there and positive; a missing peer is reported."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_render_breakdown_reports_the_passes(capsys):
    import gymnasium as gym
    from vihope_env.bench.render_profile import render_breakdown
    from vihope_env.cli.bench import main

    out = render_breakdown(steps=3, repeats=1, image_size=(64, 48))
    for key in ("step_full_observation_ms", "step_without_camera_ms", "pass_a_rgb_depth_ms", "passes_a_b_ms",
                "pass_a_hand_hidden_ms"):
        assert out[key] > 0, key
    assert out["hand_drawing_ms"] == out["pass_a_rgb_depth_ms"] - out["pass_a_hand_hidden_ms"]
    assert (out["image_width"], out["image_height"]) == (64.0, 48.0)
    env = gym.make("ViHOPE-InHand-v0", image_size=(64, 48))
    env.reset(seed=0)
    assert env.unwrapped.camera.K.shape == (3, 3)                  # the public handle the profile uses
    env.close()
    blind = gym.make("ViHOPE-InHand-v0", modalities=("tactile", "proprio"))
    blind.reset(seed=0)
    assert blind.unwrapped.camera is None
    blind.close()
    assert main(["perf", "--render-breakdown", "--steps", "2", "--repeats", "1"]) == 0
    assert "hand_drawing_ms" in capsys.readouterr().out


def test_paired_peer_unavailable_is_reported_not_raised(tmp_path):
    import importlib.util
    import sys

    from vihope_env.bench.perf import PEER_ID, measure_paired

    missing = measure_paired(str(tmp_path / "no-such-python"), steps=2, repeats=1)
    assert missing["available"] is False and "no-such-python" in missing["reason"]
    if importlib.util.find_spec("gymnasium_robotics") is None:   # no peer here: the child's import error names it
        out = measure_paired(sys.executable, steps=2, repeats=1)
        assert out["available"] is False and PEER_ID in out["reason"] and "gymnasium_robotics" in out["reason"]


def test_paired_blocks_with_the_real_peer():
    import pytest

    from vihope_env.bench.perf import default_peer_python, measure_paired

    out = measure_paired(default_peer_python(), steps=5, peer_steps=5, repeats=2, modalities=("tactile", "proprio"))
    if not out["available"]:
        pytest.skip(f"no peer interpreter (scripts/setup_peer.sh makes one): {out['reason']}")
    assert len(out["ratios"]) == 2 and out["ours_steps_per_s"] > 0 and out["peer_steps_per_s"] > 0
    ratios = sorted(out["ratios"])
    assert ratios[0] - 1e-3 <= out["ratio_median"] <= ratios[-1] + 1e-3   # ratios are rounded to 3 places


def test_tactile_backends_are_paired_in_one_process():
    from vihope_env import tactile_kernel
    from vihope_env.bench.perf import _warm_env, measure_tactile_backends

    if not tactile_kernel.enabled_by_default():
        import pytest
        pytest.skip("numba is not available here")
    out = measure_tactile_backends(steps=3, repeats=2)
    assert out["numba_steps_per_s"] > 0 and out["numpy_steps_per_s"] > 0 and out["numba_over_numpy_median"] > 0
    (numba_env, _), (numpy_env, _) = _warm_env(numba=True), _warm_env(numba=False)
    assert numba_env.unwrapped._tactile.compiled and not numpy_env.unwrapped._tactile.compiled
    numba_env.close()
    numpy_env.close()


def test_perf_compare_pairs_two_checkouts(tmp_path, capsys):
    import shutil
    from pathlib import Path

    import pytest

    import vihope_env
    from vihope_env.bench.perf_compare import compare_checkouts
    from vihope_env.cli.bench import main

    repo = Path(vihope_env.__file__).resolve().parents[1]
    other = tmp_path / "other"
    shutil.copytree(repo / "vihope_env", other / "vihope_env", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("vihope", "assets", "tasks"):
        (other / name).symlink_to(repo / name)
    out = compare_checkouts(other, pairs=2, steps=5)
    assert out["baseline_steps_per_s"] > 0 and out["steps_per_s"] > 0
    lo, hi = out["speedup_quartiles"]
    assert 0 < lo <= out["speedup_median"] <= hi
    assert out["make_kwargs"] == {"modalities": ["tactile", "proprio"]}
    with pytest.raises(ValueError, match="this checkout"):
        compare_checkouts(repo, pairs=1, steps=1)
    with pytest.raises(ValueError, match="holding vihope_env/__init__.py"):
        compare_checkouts(tmp_path, pairs=1, steps=1)
    assert main(["perf-compare", "--baseline", str(other), "--pairs", "1", "--steps", "2"]) == 0
    assert '"speedup_median"' in capsys.readouterr().out


def test_latency_command_reports_estimator_icp_and_filter(capsys):
    import json

    from vihope_env.cli.bench import main

    assert main(["latency", "-n", "3", "--batch-size", "4", "--stages"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"preprocess", "encoder", "heads", "decoder", "rest"} <= set(out["stages"]["stages_ms"])
    est = out["estimator"]
    assert est["median_ms_batch1"] > 0 and est["p90_ms_batch1"] >= est["median_ms_batch1"]
    assert est["throughput_fps_batch_B"] > 0 and est["n"] == 3
    assert out["icp_median_ms_batch1"] > 0
    assert 0 < out["filter_update_median_ms"] < est["median_ms_batch1"] * 10
    assert out["decode_voxels"] is True
    import torch

    # the host is part of the figure: the CPU, its core count, the kernels torch dispatches to
    assert out["cpu"]["model"] and out["cpu"]["cores"] >= 1
    assert out["cpu"]["torch_capability"] == torch.backends.cpu.get_cpu_capability()
    # pose only: the decoder never runs, so the stage table has no decoder row
    assert main(["latency", "-n", "2", "--batch-size", "2", "--stages", "--no-voxels"]) == 0
    pose_only = json.loads(capsys.readouterr().out)
    assert pose_only["decode_voxels"] is False and "decoder" not in pose_only["stages"]["stages_ms"]


def test_latency_command_times_a_baseline_in_alternating_rounds(capsys, tmp_path):
    import json

    from vihope_env.cli.bench import main

    assert main(["latency", "-n", "3", "--batch-size", "4", "--baseline", "vihope_default", "--rounds", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimator"]["batch_size"] == 4      # --batch-size is the throughput batch
    cmp = out["comparison"]
    assert cmp["baseline_checkpoint"].endswith("vihope_default.pt") and cmp["rounds"] == 2
    for side in ("candidate", "baseline"):
        assert len(cmp[side]["round_medians_ms"]) == 2 and cmp[side]["median_ms_batch1"] > 0
        assert cmp[side]["throughput_fps_batch_B"] > 0
    lo, hi = cmp["ratio_range"]
    assert 0 < lo <= cmp["ratio_median"] <= hi
    assert main(["latency", "-n", "1", "--batch-size", "1", "--baseline", str(tmp_path / "nope.pt")]) == 2
    assert f"checkpoint file {tmp_path / 'nope.pt'} does not exist" in capsys.readouterr().err
    assert main(["latency", "--rounds", "0"]) == 2
    assert "--rounds must be >= 1, got 0" in capsys.readouterr().err


def test_latency_command_sets_torch_threads_for_the_run(capsys):
    import json

    import torch

    from vihope_env.cli.bench import main

    before = torch.get_num_threads()
    try:
        assert main(["latency", "-n", "2", "--batch-size", "2", "--no-voxels", "--threads", "1"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["torch_threads"] == 1 and out["estimator"]["torch_threads"] == 1
        assert torch.get_num_threads() == 1          # process-wide, as the help says
    finally:
        torch.set_num_threads(before)
    assert main(["latency", "--threads", "0"]) == 2
    assert "--threads must be >= 1, got 0" in capsys.readouterr().err


def test_filter_update_ms_times_real_updates():
    from vihope.frame import PoseEstimate
    from vihope_env.bench.latency import filter_update_ms

    ests = [PoseEstimate(np.array([0.0, 0.0, 0.3 + 1e-4 * i]), np.array([1.0, 0.01 * i, 0.0, 0.0]),
                         valid=True, reason="", latency_ms=1.0) for i in range(10)]
    ms = filter_update_ms(ests, symmetry=None, dt=0.04, repeats=30)
    assert np.isfinite(ms) and ms > 0


@pytest.mark.slow
def test_latency_vs_revision_script_times_this_code_against_a_revision():
    import shutil
    import subprocess
    from pathlib import Path

    import vihope_env

    repo = Path(vihope_env.__file__).resolve().parents[1]
    if not (repo / ".git").exists() or shutil.which("git") is None or not (repo / ".venv/bin/python").exists():
        pytest.skip("needs a git checkout with its .venv (scripts/setup.sh)")
    run = subprocess.run(["bash", str(repo / "scripts/latency_vs_revision.sh"), "HEAD", "2", "3", "1"],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stdout.strip().splitlines()
    assert [line.split(":")[0] for line in lines[:2]] == ["round 0", "round 1"]
    assert lines[-1].startswith("batch-1 median: this checkout") and "over 2 rounds in one process, 1 threads" in lines[-1]
    # HEAD's code is this checkout's unless the working tree has changes to vihope/: estimates agree
    agree = lines[-1].split("estimates agree to ")[1].split()
    assert float(agree[0]) < 1e-3 and float(agree[3]) < 0.1
    bad = subprocess.run(["bash", str(repo / "scripts/latency_vs_revision.sh")], capture_output=True, text=True)
    assert bad.returncode != 0 and "usage" in bad.stderr
    bad = subprocess.run(["bash", str(repo / "scripts/latency_vs_revision.sh"), "no-such-revision"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "git archive no-such-revision vihope failed" in bad.stderr
