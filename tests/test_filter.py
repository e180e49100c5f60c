"""Behaviour of the symmetry-aware temporal pose filter on synthetic trajectories."""

import math

import numpy as np
import pytest

from filter_trajectories import flip_frames, noisy_estimates, smooth_trajectory
from vihope.filter import PoseFilter, PoseFilterConfig
from vihope.frame import PoseEstimate
from vihope.geometry import (
    angular_error,
    quat_canonical,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_multiply,
)
from vihope.metrics import angular_error_deg, flip_rate, position_error
from vihope.symmetry import Symmetry

Z_FLIP_SYM = Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),))  # 180 deg about the object's z axis


def sym_error_deg(q_true: np.ndarray, q_est: np.ndarray, symmetry: Symmetry | None) -> np.ndarray:
    """Symmetry-aware angular error (deg) by brute force over the discrete symmetry set."""
    if symmetry is None or symmetry.near_symmetric:
        return angular_error_deg(q_true, q_est)
    rots = symmetry.rotations()
    errs = [np.degrees(angular_error(q_true, quat_multiply(q_est, s[None]))) for s in rots]
    return np.min(np.stack(errs), axis=0)


def run(flt: PoseFilter, estimates):
    return [flt.update(e) for e in estimates]


@pytest.mark.parametrize("symmetry, flip_axis", [
    (Z_FLIP_SYM, (0.0, 0.0, 1.0)),                                   # flip about the symmetry axis
    (Z_FLIP_SYM, (1.0, 0.0, 0.0)),                                   # flip about a non-symmetry axis
    (None, (1.0, 0.0, 0.0)),                                         # asymmetric object
    (Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),), near_symmetric=True), (0.0, 0.0, 1.0)),  # scissors
])
def test_filter_removes_flips_and_lowers_error(symmetry, flip_axis):
    rng = np.random.default_rng(7)
    pos, quat = smooth_trajectory(rng)
    flips = flip_frames(rng, len(quat))
    ests = noisy_estimates(rng, pos, quat, flips, flip_axis)
    outs = run(PoseFilter(symmetry), ests)
    assert all(o.valid for o in outs)
    q_raw = np.array([e.quaternion for e in ests])
    q_flt = np.array([o.quaternion for o in outs])
    raw_err = sym_error_deg(quat, q_raw, symmetry)
    flt_err = sym_error_deg(quat, q_flt, symmetry)
    expected_raw_flips = 0.0 if symmetry is Z_FLIP_SYM and flip_axis[2] == 1.0 else flips.mean()
    assert flip_rate(raw_err) == pytest.approx(expected_raw_flips, abs=0.01)
    assert flip_rate(angular_error_deg(quat, q_raw)) > 0.1  # the plain metric sees every flip
    assert flip_rate(flt_err) == 0.0
    assert flt_err.mean() < raw_err.mean()
    assert flt_err.mean() < 4.0
    np.testing.assert_array_less(-1e-12, q_flt[:, 0])  # canonical w >= 0
    p_raw = position_error(pos, np.array([e.position for e in ests]))
    p_flt = position_error(pos, np.array([o.position for o in outs]))
    assert p_flt.mean() < p_raw.mean()


def test_sign_flipped_measurements_give_identical_outputs():
    rng = np.random.default_rng(3)
    pos, quat = smooth_trajectory(rng, n=80)
    ests = noisy_estimates(rng, pos, quat, flip_frames(rng, 80))
    negated = [PoseEstimate(e.position, -np.asarray(e.quaternion)) for e in ests]
    for sym in (None, Z_FLIP_SYM, Symmetry(axis=(0.0, 0.0, 1.0))):
        a = run(PoseFilter(sym), ests)
        b = run(PoseFilter(sym), negated)
        for oa, ob in zip(a, b):
            np.testing.assert_array_equal(oa.quaternion, ob.quaternion)
            np.testing.assert_array_equal(oa.position, ob.position)


def test_persistent_step_change_is_followed_after_confirmation():
    rng = np.random.default_rng(5)
    cfg = PoseFilterConfig(confirm_frames=4)
    pos, quat = smooth_trajectory(rng, n=120)
    step = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(120.0))
    quat = quat.copy()
    quat[60:] = quat_canonical(quat_multiply(quat[60:], step[None]))
    ests = noisy_estimates(rng, pos, quat, noise_deg=2.0)
    flt = PoseFilter(None, cfg)
    errs, statuses = [], []
    for e, q in zip(ests, quat):
        o = flt.update(e)
        errs.append(math.degrees(float(angular_error(q, o.quaternion))))
        statuses.append(flt.status)
    errs = np.array(errs)
    assert np.all(errs[60:63] > 90.0)             # the first 3 frames of the change are gated
    assert statuses[60].startswith("coasting: rotation residual")
    assert statuses[63].startswith("re-initialised rotation")
    assert np.all(errs[63:] < 10.0)              # followed from the 4th agreeing frame on
    assert errs[70:].mean() < 4.0


NEAR_Z_FLIP = Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),), near_symmetric=True)   # scissors-like


def plain_errors(quat: np.ndarray, outs) -> np.ndarray:
    """Plain angular error (deg) of filter outputs: a near-symmetric object's flip counts."""
    return angular_error_deg(quat, np.array([o.quaternion for o in outs]))


@pytest.mark.parametrize("symmetry, flip_axis", [
    (NEAR_Z_FLIP, (0.0, 0.0, 1.0)),               # scissors-like: the declared near-symmetry
    (None, (0.0, 0.0, 1.0)),                      # asymmetric object: a half-turn about an axis
    (Z_FLIP_SYM, (1.0, 0.0, 0.0)),                # z-symmetric object (folded) flipped about x
])
def test_face_consensus_removes_flip_runs_that_gating_accepts(symmetry, flip_axis):
    rng = np.random.default_rng(21)
    pos, quat = smooth_trajectory(rng, n=300)
    flips = rng.random(len(quat)) < 0.15          # isolated flips ...
    for start in (40, 120, 210):                  # ... and runs longer than the confirmation window
        flips[start:start + 7] = True
    flips[0] = False
    ests = noisy_estimates(rng, pos, quat, flips, flip_axis=flip_axis)
    gated = sym_error_deg(quat, np.array([o.quaternion for o in run(
        PoseFilter(symmetry, PoseFilterConfig(confirm_frames=3)), ests)]), symmetry)
    consensus = sym_error_deg(quat, np.array([o.quaternion for o in run(
        PoseFilter(symmetry, PoseFilterConfig(confirm_frames=3, face_window=30)), ests)]), symmetry)
    assert flip_rate(sym_error_deg(quat, np.array([e.quaternion for e in ests]), symmetry)) > 0.2
    assert flip_rate(gated) > 0.02                # gating took the long runs for real turns
    assert flip_rate(consensus) == 0.0
    assert consensus.mean() < 4.0


def test_face_consensus_still_follows_a_step_that_is_no_half_turn():
    rng = np.random.default_rng(5)
    pos, quat = smooth_trajectory(rng, n=120)
    step = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(120.0))
    quat = quat.copy()
    quat[60:] = quat_canonical(quat_multiply(quat[60:], step[None]))
    ests = noisy_estimates(rng, pos, quat, noise_deg=2.0)
    outs = run(PoseFilter(NEAR_Z_FLIP, PoseFilterConfig(confirm_frames=4, face_window=30)), ests)
    errs = plain_errors(quat, outs)
    assert np.all(errs[60:63] > 90.0) and np.all(errs[63:] < 10.0)   # gated, then confirmed


@pytest.mark.parametrize("wrong_until", [1, 3])
def test_face_consensus_leaves_a_wrong_starting_face(wrong_until):
    rng = np.random.default_rng(4)
    pos, quat = smooth_trajectory(rng, n=80)
    flips = np.zeros(len(quat), bool)
    flips[:wrong_until] = True                    # the track starts on the wrong face
    ests = noisy_estimates(rng, pos, quat, flips, flip_axis=(0.0, 0.0, 1.0))
    flt = PoseFilter(NEAR_Z_FLIP, PoseFilterConfig(confirm_frames=3, face_window=20))
    errs, statuses = [], []
    for e, q in zip(ests, quat):
        errs.append(float(angular_error_deg(q[None], flt.update(e).quaternion[None])[0]))
        statuses.append(flt.status)
    errs = np.array(errs)
    # the switch comes with the correct measurement that outnumbers the wrong ones (2 at least)
    switch = wrong_until - 1 + max(2, wrong_until + 1)
    assert np.all(errs[:switch] > 150.0)
    assert "face switched" in statuses[switch]
    assert np.all(errs[switch:] < 10.0)           # angular velocity and covariance came along
    assert errs[switch + 5:].mean() < 4.0


def test_face_consensus_follows_a_persistent_face_change_after_the_majority():
    rng = np.random.default_rng(6)
    pos, quat = smooth_trajectory(rng, n=150)
    flips = np.zeros(len(quat), bool)
    flips[60:] = True                             # from frame 60 on the other face, for good
    ests = noisy_estimates(rng, pos, quat, flips, flip_axis=(0.0, 0.0, 1.0))
    outs = run(PoseFilter(NEAR_Z_FLIP, PoseFilterConfig(face_window=20)), ests)
    shown = angular_error_deg(quat, np.array([o.quaternion for o in outs]))
    assert np.all(shown[:60] < 10.0)
    assert np.all(shown[60:70] < 10.0)            # a minority of the window: the old face is kept
    assert np.all(shown[71:] > 170.0)             # 11 of the last 20: the new face is output


def test_face_consensus_outputs_ignore_quaternion_signs():
    rng = np.random.default_rng(8)
    pos, quat = smooth_trajectory(rng, n=80)
    ests = noisy_estimates(rng, pos, quat, rng.random(80) < 0.3, flip_axis=(0.0, 0.0, 1.0))
    negated = [PoseEstimate(e.position, -np.asarray(e.quaternion)) for e in ests]
    cfg = PoseFilterConfig(face_window=10)
    for oa, ob in zip(run(PoseFilter(NEAR_Z_FLIP, cfg), ests), run(PoseFilter(NEAR_Z_FLIP, cfg), negated)):
        np.testing.assert_array_equal(oa.quaternion, ob.quaternion)


def test_invalid_estimates_coast_with_growing_covariance_then_track_is_lost():
    cfg = PoseFilterConfig(max_coast_frames=8)
    flt = PoseFilter(None, cfg)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    velocity = np.array([0.1, 0.0, 0.0])  # m/s
    for k in range(30):
        flt.update(PoseEstimate(velocity * k * cfg.dt, q))
    traces = [np.trace(flt.covariance)]
    outs = []
    for _ in range(cfg.max_coast_frames):
        outs.append(flt.update(PoseEstimate.invalid("occluded")))
        assert flt.coasted
        traces.append(np.trace(flt.covariance))
    assert all(o.valid for o in outs)
    assert np.all(np.diff(traces) > 0)
    # constant-velocity extrapolation of the last valid track
    expected_x = velocity[0] * (29 + cfg.max_coast_frames) * cfg.dt
    assert outs[-1].position[0] == pytest.approx(expected_x, abs=0.003)
    assert flt.status.startswith("coasting: invalid measurement (occluded)")
    lost = flt.update(PoseEstimate.invalid("occluded"))
    assert not lost.valid and "track lost" in lost.reason
    assert not flt.initialized
    again = flt.update(PoseEstimate(np.array([0.0, 0.0, 0.5]), q))
    assert again.valid
    np.testing.assert_allclose(again.position, [0.0, 0.0, 0.5])


def test_output_invalid_before_first_valid_and_reset_clears_state():
    flt = PoseFilter(Z_FLIP_SYM)
    first = flt.update(PoseEstimate.invalid("empty mask"))
    assert not first.valid and "not initialised" in first.reason and flt.covariance is None
    rng = np.random.default_rng(9)
    pos, quat = smooth_trajectory(rng, n=20)
    run(flt, noisy_estimates(rng, pos, quat))
    assert flt.initialized and flt.covariance.shape == (12, 12)
    flt.reset()
    assert not flt.initialized and flt.covariance is None and not flt.coasted
    assert not flt.update(PoseEstimate.invalid("empty mask")).valid
    q_new = quat_canonical(np.array([0.3, -0.5, 0.2, 0.7]))
    out = flt.update(PoseEstimate(np.array([0.1, 0.2, 0.3]), -q_new))
    np.testing.assert_allclose(out.position, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(out.quaternion, q_new, atol=1e-12)


def test_outputs_carry_voxels_latent_and_latency():
    flt = PoseFilter()
    vox = np.zeros((4, 4, 4), bool)
    latent = np.arange(5.0)
    est = PoseEstimate(np.zeros(3), np.array([1.0, 0, 0, 0]), latency_ms=12.5, voxels=vox,
                       latent=latent, centroid=np.ones(3), scale=0.07)
    for _ in range(2):
        out = flt.update(est)
        assert out.voxels is vox and out.latent is latent and out.latency_ms == 12.5
        assert out.scale == 0.07 and out.centroid is est.centroid


def test_continuous_axis_symmetry_keeps_output_smooth():
    rng = np.random.default_rng(11)
    sym = Symmetry(axis=(0.0, 0.0, 1.0))
    pos, quat = smooth_trajectory(rng, n=100)
    ests = []
    for p, q in zip(pos, quat):  # the estimator cannot see the spin about the can's axis
        spin = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi))
        noise = quat_from_rotvec(rng.normal(size=3) * np.radians(2.0))
        ests.append(PoseEstimate(p, quat_multiply(quat_multiply(q, noise), spin)))
    q_flt = np.array([o.quaternion for o in run(PoseFilter(sym), ests)])
    step = np.degrees(angular_error(q_flt[1:], q_flt[:-1]))
    assert step.max() < 8.0  # no jumps about the axis
    axis_err = [np.degrees(np.arccos(np.clip(
        (quat_to_z(q_t) @ quat_to_z(q_f)), -1, 1))) for q_t, q_f in zip(quat, q_flt)]
    assert np.mean(axis_err) < 3.0


def quat_to_z(q: np.ndarray) -> np.ndarray:
    """The object's z axis in the camera frame."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
