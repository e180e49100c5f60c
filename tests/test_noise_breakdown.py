"""scripts/noise_breakdown.py: its grouping of noisy frames by what their mask did, and the script end to end."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "noise_breakdown.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("noise_breakdown", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_each_frame_falls_in_one_group_and_the_shares_split_the_excess(script):
    keys = [(0, 0, 0), (0, 1, 0), (1, 0, 2), (1, 1, 2)]
    exact_err = dict(zip(keys, [2.0, 2.0, 3.0, 3.0]))
    noisy_err = dict(zip(keys, [12.0, 8.0, 4.0, 3.0]))              # excess 10 + 6 + 1 + 0 = 17
    def pts(share: float, count: int):
        return script.FramePoints(share, count, 0.5, 0.01)

    exact_pts = dict(zip(keys, [pts(0.0, 100)] * 4))
    noisy_pts = dict(zip(keys, [pts(0.20, 100), pts(0.0, 50), pts(0.01, 99), pts(0.0, 100)]))  # foreign, lost, noise
    rows = {r["group"]: r for r in script.breakdown(noisy_err, exact_err, noisy_pts, exact_pts, 0.05, 0.9)}
    assert [rows[g]["frames"] for g in ("foreign points", "lost points", "depth noise only", "all")] == [1, 1, 2, 4]
    assert rows["foreign points"]["share"] == pytest.approx(10 / 17)
    assert rows["lost points"]["share"] == pytest.approx(6 / 17)
    assert rows["depth noise only"]["noisy_deg"] == pytest.approx(3.5)
    assert rows["depth noise only"]["exact_deg"] == pytest.approx(3.0)
    assert rows["all"]["share"] == pytest.approx(1.0)
    assert rows["foreign points"]["in_front"] == 0.5 and rows["foreign points"]["distance"] == 0.01   # its one frame
    # a frame both foreign and short of points counts once, as foreign
    noisy_pts[(0, 0, 0)] = pts(0.20, 10)
    again = {r["group"]: r for r in script.breakdown(noisy_err, exact_err, noisy_pts, exact_pts, 0.05, 0.9)}
    assert again["foreign points"]["frames"] == 1 and again["lost points"]["frames"] == 1


def test_unpaired_splits_are_refused(script):
    frame = script.FramePoints(0.0, 1, 0.0, 0.0)
    with pytest.raises(ValueError, match="no frame of the noisy split has a partner"):
        script.breakdown({(0, 0, 0): 1.0}, {(9, 0, 0): 1.0}, {(0, 0, 0): frame}, {(9, 0, 0): frame}, 0.05, 0.9)


def test_exact_frames_hold_no_foreign_points_until_the_threshold_enters_the_surface(synthetic_root,
                                                                                    tiny_grid_checkpoint):
    def run(*extra: str) -> tuple[dict[str, int], str]:
        done = subprocess.run([sys.executable, str(SCRIPT), "--noisy", str(synthetic_root), "--exact",
                               str(synthetic_root), "--split", "val", "--checkpoint", str(tiny_grid_checkpoint),
                               *extra], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        rows = re.finditer(r"^\| ([a-z ]+) \| (\d+) \|", done.stdout, re.M)
        return {m.group(1): int(m.group(2)) for m in rows}, done.stdout

    plain, text = run()
    assert plain["all"] > 0
    assert plain["depth noise only"] == plain["all"] and plain["foreign points"] == plain["lost points"] == 0
    assert "in front of the surface" not in text                # no frame to describe
    tight, text = run("--threshold", "0.0005")               # half a millimetre: the samples' own spacing
    assert tight["foreign points"] == tight["all"]
    line = re.search(rf"foreign points of those {tight['all']} frames: (\d+)% in front .* ([\d.]+) cm", text)
    assert line and 0 <= int(line.group(1)) <= 100 and 0 < float(line.group(2)) < 1, text


@pytest.mark.parametrize("flag, value, message", [("--threshold", "0", "--threshold must be a positive distance"),
                                                  ("--foreign", "1.5", "--foreign must be a share"),
                                                  ("--kept", "-1", "--kept must be a positive ratio")])
def test_bad_thresholds_are_refused_before_any_work(flag, value, message, tmp_path):
    args = ["--noisy", str(tmp_path), "--exact", str(tmp_path), flag, value]
    done = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and message in done.stderr, done.stderr[-2000:]
