"""The pose filter's folding, tuning, configuration files and symmetry hypotheses."""

import math

import numpy as np
import pytest

from filter_trajectories import flip_frames, noisy_estimates, smooth_trajectory
from vihope.filter import (PoseFilter, PoseFilterConfig, fold_to_reference, load_filter_config, score_candidates,
                           score_filter, tune_filter)
from vihope.frame import PoseEstimate
from vihope.geometry import angular_error, quat_from_axis_angle, quat_multiply, random_quaternion
from vihope.symmetry import Symmetry, flip_hypotheses

Z_FLIP_SYM = Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),))  # 180 deg about the object's z axis
NEAR_Z_FLIP = Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),), near_symmetric=True)   # scissors-like


def test_fold_to_reference_exact_for_continuous_and_discrete():
    rng = np.random.default_rng(2)
    q_ref = random_quaternion(rng)
    spin = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 2.345)
    folded = fold_to_reference(quat_multiply(q_ref, spin), q_ref, Symmetry(axis=(0.0, 0.0, 1.0)))
    np.testing.assert_allclose(folded, q_ref, atol=1e-9)
    flip = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi)
    folded = fold_to_reference(-quat_multiply(q_ref, flip), q_ref, Z_FLIP_SYM)
    np.testing.assert_allclose(folded, q_ref, atol=1e-9)
    # without symmetry only the sign is aligned
    folded = fold_to_reference(-quat_multiply(q_ref, flip), q_ref, None)
    assert np.dot(folded, q_ref) >= 0.0
    assert np.degrees(angular_error(folded, q_ref)) == pytest.approx(180.0, abs=1e-6)


def test_tune_filter_prefers_gating_on_flipped_validation_data():
    rng = np.random.default_rng(13)
    trajectories = []
    for _ in range(2):
        pos, quat = smooth_trajectory(rng, n=100)
        trajectories.append((np.concatenate([pos, quat], 1),
                             noisy_estimates(rng, pos, quat, flip_frames(rng, 100))))
    best = tune_filter(trajectories, {"gate_deg": [179.9, 50.0], "rotation_measurement_noise": [0.08]})
    assert isinstance(best, PoseFilterConfig) and best.gate_deg == 50.0
    no_gate = score_filter(PoseFilterConfig(gate_deg=179.9), trajectories)
    gated = score_filter(PoseFilterConfig(gate_deg=50.0), trajectories)
    assert gated < 0.5 * no_gate
    raw = score_filter(None, trajectories)     # the unfiltered estimates: the flips count in full
    assert gated < 0.5 * raw
    flip_share = np.mean([not e.valid or np.degrees(angular_error(e.quaternion, p[3:])) > 90
                          for p_t, ests in trajectories for p, e in zip(p_t, ests)])
    assert raw > 180.0 * flip_share * 0.9      # each flip costs about 180 deg on its own
    scored = score_candidates(trajectories, {"gate_deg": [179.9, 50.0]})    # every candidate, in grid order
    assert [c.gate_deg for c, _ in scored] == [179.9, 50.0]
    assert [score for _, score in scored] == [no_gate, gated]
    listed = tune_filter(trajectories, [PoseFilterConfig(gate_deg=179.9), PoseFilterConfig()])
    assert listed == PoseFilterConfig()
    with pytest.raises(ValueError, match="unknown PoseFilterConfig fields"):
        tune_filter(trajectories, {"gate": [1.0]})
    with pytest.raises(ValueError, match="candidates is empty"):
        tune_filter(trajectories, [])


def test_filter_tuning_imports_first_in_a_fresh_interpreter():
    import subprocess
    import sys

    # vihope.filter re-exports the tuning helpers and vihope.filter_tuning imports PoseFilter from it:
    # either may be the first import of a process (a spawned scoring worker imports filter_tuning)
    code = ("import vihope.filter_tuning as t, vihope.filter as f; "
            "assert f.score_filter is t.score_filter and f.load_filter_config is t.load_filter_config")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with pytest.raises(AttributeError, match="has no attribute 'nosuch'"):
        import vihope.filter

        vihope.filter.nosuch


def test_score_candidates_in_worker_processes_gives_the_same_scores():
    rng = np.random.default_rng(14)
    pos, quat = smooth_trajectory(rng, n=60)
    trajectories = [(np.concatenate([pos, quat], 1), noisy_estimates(rng, pos, quat, flip_frames(rng, 60)))]
    grid = {"gate_deg": [179.9, 50.0, 35.0], "confirm_frames": [3, 5]}
    one = score_candidates(trajectories, grid)
    two = score_candidates(trajectories, grid, workers=2)
    assert [c for c, _ in two] == [c for c, _ in one]
    assert [score for _, score in two] == [score for _, score in one]      # the same floats, not close ones
    assert len({score for _, score in one}) > 1                             # the grid's candidates differ
    with pytest.raises(ValueError, match="workers must be a positive integer, got 0"):
        score_candidates(trajectories, grid, workers=0)
    with pytest.raises(ValueError, match="trajectory 0 must be"):
        score_candidates([(np.zeros((2, 7)),)], grid, workers=2)


@pytest.mark.parametrize("kwargs, field", [
    ({"dt": 0.0}, "dt"),
    ({"gate_deg": 200.0}, "gate_deg"),
    ({"confirm_frames": 0}, "confirm_frames"),
    ({"confirm_frames": 2.5}, "confirm_frames"),
    ({"rotation_measurement_noise": float("nan")}, "rotation_measurement_noise"),
    ({"max_coast_frames": -1}, "max_coast_frames"),
    ({"face_window": -1}, "face_window"),
    ({"face_window": True}, "face_window"),
])
def test_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=rf"PoseFilterConfig\.{field} must be"):
        PoseFilterConfig(**kwargs)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="PoseFilterConfig"):
        PoseFilter(config={"dt": 0.04})
    flt = PoseFilter()
    with pytest.raises(ValueError, match="PoseEstimate"):
        flt.update((np.zeros(3), np.array([1.0, 0, 0, 0])))
    with pytest.raises(ValueError, match="NaN"):
        flt.update(PoseEstimate(np.array([np.nan, 0, 0]), np.array([1.0, 0, 0, 0])))


def test_load_filter_config_reads_tuned_files_and_names_bad_ones(tmp_path):
    good = tmp_path / "f.json"
    good.write_text('{"gate_deg": 70, "confirm_frames": 3, "dt": 0.01, "_tuned_on": {"split": "val"}}')
    cfg = load_filter_config(good)
    assert cfg == PoseFilterConfig(gate_deg=70.0, confirm_frames=3, dt=0.01)
    assert load_filter_config(good, dt=0.048).dt == 0.048
    for text, message in (("{oops", "not a JSON file"), ("[1, 2]", "expected a JSON object"),
                          ('{"gate": 3}', r"unknown fields \['gate'\]"),
                          ('{"gate_deg": 500}', "gate_deg")):
        good.write_text(text)
        with pytest.raises(ValueError, match=message):
            load_filter_config(good)
    with pytest.raises(FileNotFoundError):
        load_filter_config(tmp_path / "missing.json")


@pytest.mark.parametrize("symmetry, size", [
    (None, 4),                                                     # identity + half-turns about x, y, z
    (NEAR_Z_FLIP, 4),                                              # its flip is one of them
    (Symmetry(discrete=((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)),), near_symmetric=True), 8),
    (Symmetry(discrete=((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)),)), 4),   # folded, not a hypothesis
])
def test_flip_hypotheses_form_a_group(symmetry, size):
    hyps = flip_hypotheses(symmetry)
    assert hyps.shape == (size, 4)
    np.testing.assert_allclose(hyps[0], [1.0, 0.0, 0.0, 0.0])
    for a in hyps:                                                 # closed: every product is a member
        for b in hyps:
            prod = quat_multiply(a, b)
            assert np.max(np.abs(hyps @ prod)) == pytest.approx(1.0, abs=1e-9)
