"""scripts/probe_rotation.py's decode and modes probes (the README's rotation-fit and two-mode figures) run end to end."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from vihope.checkpoint import save_checkpoint
from vihope.ensemble import merge_head_members

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "probe_rotation.py"


@pytest.fixture(scope="module")
def grid_ensemble(tiny_grid_checkpoint, tmp_path_factory):
    """A two-member ensemble of tiny grid heads (256 rotations) trained for one epoch on the synthetic data."""
    path = tmp_path_factory.mktemp("grid_ensemble") / "ensemble.pt"
    save_checkpoint(path, merge_head_members([tiny_grid_checkpoint] * 2))
    return path, tiny_grid_checkpoint


def _probe(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=600)


def test_decode_prints_both_decoders_per_object_and_their_paired_difference(synthetic_root, grid_ensemble):
    done = _probe("decode", "--data", str(synthetic_root), "--split", "val", "--checkpoint", str(grid_ensemble[0]),
                  "--modes", "2")
    assert done.returncode == 0, done.stderr[-2000:]
    summary = re.search(r"val \((\d+) frames, (\d+) trajectories\): Angular-S ([\d.]+) -> ([\d.]+) deg .*paired "
                        r"([-+][\d.]+) \+- ([\d.]+)", done.stdout)
    assert summary, done.stdout
    shifted, fitted, paired = (float(summary.group(i)) for i in (3, 4, 5))
    assert abs((fitted - shifted) - paired) < 2e-3            # the paired mean is the difference of the means
    assert "mean shift" in done.stdout and "least expected error among 2 modes" in done.stdout
    # a single grid head decodes the same way
    single = _probe("decode", "--data", str(synthetic_root), "--split", "val", "--checkpoint", str(grid_ensemble[1]))
    assert single.returncode == 0 and "val (" in single.stdout, single.stderr[-2000:]


def test_modes_fits_a_choice_on_held_out_data_and_the_probes_refuse_what_they_cannot_read(synthetic_root,
                                                                                          grid_ensemble):
    done = _probe("modes", "--data", str(synthetic_root), "--split", "val", "--checkpoint", str(grid_ensemble[0]),
                  "--train-data", f"{synthetic_root},{synthetic_root}")
    assert done.returncode == 0, done.stderr[-2000:]
    first, better = (float(v) for v in re.search(r"first mode ([\d.]+) deg, the better of two ([\d.]+)",
                                                  done.stdout).groups())
    assert better <= first + 1e-9                              # a perfect choice is never worse than the first mode
    assert len(re.findall(r"^l2 ", done.stdout, flags=re.M)) == 3
    mlp = _probe("modes", "--chooser", "mlp", "--data", str(synthetic_root), "--split", "val", "--checkpoint",
                 str(grid_ensemble[0]), "--train-data", str(synthetic_root))
    assert mlp.returncode == 0 and len(re.findall(r"^l2 ", mlp.stdout, flags=re.M)) == 1, mlp.stderr[-2000:]
    # a one-head model has no ensemble probabilities to choose between; modes needs held-out data
    single = _probe("modes", "--data", str(synthetic_root), "--checkpoint", str(grid_ensemble[1]),
                    "--train-data", str(synthetic_root))
    assert single.returncode != 0 and "is not a grid-head ensemble" in single.stderr
    missing = _probe("modes", "--data", str(synthetic_root), "--checkpoint", str(grid_ensemble[0]))
    assert missing.returncode != 0 and "--train-data" in missing.stderr
