"""ICP tracker on depth images ray-cast from trimesh primitives (no simulator needed)."""

import numpy as np
import pytest
import trimesh

from vihope.frame import VisuoTactileFrame
from vihope.geometry import (
    angular_error,
    pose_to_matrix,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_multiply,
    quat_to_matrix,
    random_quaternion,
)
from vihope.icp import (ICPConfig, ICPTracker, free_space_violation, orientation_hypotheses, sample_surface,
                        visuotactile_cloud)
from vihope.metrics import add_s

K = np.array([[220.0, 0.0, 63.5], [0.0, 220.0, 63.5], [0.0, 0.0, 1.0]])


def render_frame(mesh: trimesh.Trimesh, pose: np.ndarray, name: str, tactile: np.ndarray | None = None,
                 size: int = 128) -> VisuoTactileFrame:
    """Ray-cast depth + mask of ``mesh`` at ``pose`` (T_cam_obj) through the pinhole ``K``."""
    moved = mesh.copy()
    moved.apply_transform(pose_to_matrix(pose))
    v, u = np.mgrid[0:size, 0:size]
    dirs = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1], np.ones(size * size)], 1)
    loc, ray, _ = moved.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    depth = np.zeros(size * size, np.float32)
    depth[ray] = loc[:, 2]
    depth = depth.reshape(size, size)
    tp = np.zeros((0, 3), np.float32) if tactile is None else tactile
    return VisuoTactileFrame(np.zeros((size, size, 3), np.uint8), depth, (depth > 0).astype(np.uint8), K,
                             tactile_points=tp, object_name=name)


def l_shape() -> trimesh.Trimesh:
    """An asymmetric L-shaped solid (no rotational symmetry)."""
    a = trimesh.creation.box((0.08, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.05, 0.02))
    b.apply_translation((0.03, 0.025, 0.0))
    return trimesh.boolean.union([a, b], engine="manifold")


MESHES = {
    "box": trimesh.creation.box((0.06, 0.04, 0.03)),
    "can": trimesh.creation.cylinder(radius=0.02, height=0.08),
    "ell": l_shape(),
}


@pytest.fixture(scope="module")
def models():
    rng = np.random.default_rng(0)
    return {name: sample_surface(m.vertices, m.faces, 3000, rng) for name, m in MESHES.items()}


def errors(pose_true: np.ndarray, pose_est: np.ndarray, name: str) -> tuple[float, float]:
    """Position error (mm) and rotation error (deg); for the can, the angle between the axes."""
    pos_mm = 1000.0 * float(np.linalg.norm(pose_true[:3] - pose_est[:3]))
    if name == "can":
        z_true = quat_to_matrix(pose_true[3:])[:, 2]
        z_est = quat_to_matrix(pose_est[3:])[:, 2]
        return pos_mm, float(np.degrees(np.arccos(np.clip(z_true @ z_est, -1.0, 1.0))))
    return pos_mm, float(np.degrees(angular_error(pose_true[3:], pose_est[3:])))


def perturb(pose: np.ndarray, rng: np.random.Generator, deg: float, mm: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dq = quat_from_rotvec(np.radians(deg) * axis)
    dt = rng.normal(size=3)
    return np.concatenate([pose[:3] + mm / 1000.0 * dt / np.linalg.norm(dt), quat_multiply(pose[3:], dq)])


@pytest.mark.parametrize("name", ["box", "can", "ell"])
def test_recovers_known_pose_from_partial_cloud_when_initialised_near(models, name):
    rng = np.random.default_rng(1)
    tracker = ICPTracker(models)
    for _ in range(4):
        pose = np.concatenate([[0.01, -0.005, 0.35], random_quaternion(rng)])
        frame = render_frame(MESHES[name], pose, name)
        est = tracker.estimate(frame, init_pose=perturb(pose, rng, deg=8.0, mm=6.0))
        assert est.valid, est.reason
        pos_mm, ang_deg = errors(pose, est.pose, name)
        assert pos_mm < 2.0 and ang_deg < 2.0, (pos_mm, ang_deg)
        cloud = visuotactile_cloud(frame, ICPConfig().max_points)  # the (subsampled) cloud fitted
        np.testing.assert_allclose(est.centroid, cloud.mean(axis=0), atol=1e-9)


def test_acquires_from_hypotheses_without_initial_pose(models):
    rng = np.random.default_rng(2)
    tracker = ICPTracker(models)
    for name in ("box", "ell"):
        pose = np.concatenate([[0.0, 0.01, 0.33], random_quaternion(rng)])
        tracker.reset()
        est = tracker.estimate(render_frame(MESHES[name], pose, name))
        assert est.valid, est.reason
        # ADD-S folds the box's symmetric flips; the sampled model's spacing limits it to ~1 mm
        assert add_s(models[name][0], pose[None], est.pose[None])[0] < 0.002


def test_face_on_box_is_disambiguated_by_free_space(models):
    # seen face-on, the 6x3 cm face also fits inside the 6x4 cm face: only free space tells them apart
    face_on = quat_multiply(quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2),
                            quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(20.0)))
    pose = np.concatenate([[0.005, 0.0, 0.3], face_on])
    frame = render_frame(MESHES["box"], pose, "box")
    est = ICPTracker(models).estimate(frame)
    assert est.valid
    assert add_s(models["box"][0], pose[None], est.pose[None])[0] < 0.002
    pts, nrm = models["box"]
    assert free_space_violation(pose, pts, nrm, frame) < 0.02
    swapped = np.concatenate([pose[:3], quat_multiply(face_on, quat_from_axis_angle(
        np.array([1.0, 0.0, 0.0]), np.pi / 2))])
    assert free_space_violation(swapped, pts, nrm, frame) > 0.1


def test_tracks_slowly_moving_object_with_tactile_points(models):
    rng = np.random.default_rng(3)
    mesh = MESHES["ell"]
    tracker = ICPTracker(models)
    pose = np.concatenate([[0.0, 0.0, 0.35], random_quaternion(rng)])
    spin = quat_from_axis_angle(np.array([0.3, 1.0, 0.2]), np.radians(1.5))  # per frame, camera frame
    surface_pts = sample_surface(mesh.vertices, mesh.faces, 40, rng)[0]
    latencies = []
    for k in range(15):
        tactile = (surface_pts @ quat_to_matrix(pose[3:]).T + pose[:3]).astype(np.float32)
        frame = render_frame(mesh, pose, "ell", tactile=tactile)
        est = tracker.estimate(frame, init_pose=perturb(pose, rng, 5.0, 4.0) if k == 0 else None)
        assert est.valid, est.reason
        pos_mm, ang_deg = errors(pose, est.pose, "ell")
        assert pos_mm < 2.0 and ang_deg < 2.0, (k, pos_mm, ang_deg)
        latencies.append(est.latency_ms)
        pose = np.concatenate([pose[:3] + [0.002, -0.001, 0.001], quat_multiply(spin, pose[3:])])
    assert tracker.last_result.iterations <= ICPConfig().max_iterations
    assert all(lat > 0.0 for lat in latencies)


def test_tactile_points_alone_are_enough(models):
    rng = np.random.default_rng(4)
    mesh = MESHES["ell"]
    pose = np.concatenate([[0.0, 0.0, 0.3], random_quaternion(rng)])
    pts = sample_surface(mesh.vertices, mesh.faces, 200, rng)[0] @ quat_to_matrix(pose[3:]).T + pose[:3]
    empty = np.zeros((32, 32), np.float32)
    frame = VisuoTactileFrame(np.zeros((32, 32, 3), np.uint8), empty, empty.astype(np.uint8), K,
                              tactile_points=pts.astype(np.float32), object_name="ell")
    est = ICPTracker(models).estimate(frame, init_pose=perturb(pose, rng, 6.0, 4.0))
    assert est.valid
    pos_mm, ang_deg = errors(pose, est.pose, "ell")
    assert pos_mm < 2.0 and ang_deg < 2.0


def test_too_few_points_is_invalid_and_keeps_the_track(models):
    tracker = ICPTracker(models, ICPConfig(min_points=30))
    pose = np.concatenate([[0.0, 0.0, 0.35], [1.0, 0.0, 0.0, 0.0]])
    good = render_frame(MESHES["box"], pose, "box")
    assert tracker.estimate(good, init_pose=pose).valid
    depth = np.zeros((128, 128), np.float32)
    mask = np.zeros((128, 128), np.uint8)
    depth[60:62, 60:65] = 0.35
    mask[60:62, 60:65] = 1                       # 10 pixels < 30
    few = VisuoTactileFrame(np.zeros((128, 128, 3), np.uint8), depth, mask, K, object_name="box")
    est = tracker.estimate(few)
    assert not est.valid and "too few points: 10 < min_points=30" in est.reason
    again = tracker.estimate(good)                # the previous pose is still the starting point
    assert again.valid and errors(pose, again.pose, "box")[0] < 2.0


def test_lost_fit_is_invalid_and_next_frame_reacquires(models):
    rng = np.random.default_rng(5)
    tracker = ICPTracker(models)
    pose = np.concatenate([[0.0, 0.0, 0.35], random_quaternion(rng)])
    frame = render_frame(MESHES["ell"], pose, "ell")
    assert tracker.estimate(frame, init_pose=pose).valid
    far = np.concatenate([pose[:3] + [0.2, 0.0, 0.0], pose[3:]])   # 20 cm away: no correspondences
    lost = tracker.estimate(frame, init_pose=far)
    assert not lost.valid and "lost the track" in lost.reason
    est = tracker.estimate(frame)                 # acquisition from hypotheses
    assert est.valid and errors(pose, est.pose, "ell")[0] < 2.0


def test_unknown_object_and_bad_inputs(models):
    tracker = ICPTracker(models)
    frame = render_frame(MESHES["box"], np.array([0, 0, 0.35, 1.0, 0, 0, 0]), "mug")
    with pytest.raises(ValueError, match=r"unknown object 'mug'.*\['box', 'can', 'ell'\]"):
        tracker.estimate(frame)
    with pytest.raises(ValueError, match="init_pose must be a finite"):
        tracker.estimate(render_frame(MESHES["box"], np.array([0, 0, 0.35, 1.0, 0, 0, 0]), "box"),
                         init_pose=np.zeros(6))
    with pytest.raises(ValueError, match="models is empty"):
        ICPTracker({})
    with pytest.raises(ValueError, match=r"model 'x' must be \(points \(M, 3\), normals \(M, 3\)\)"):
        ICPTracker({"x": (np.zeros((10, 3)), np.zeros((10, 2)))})
    single = ICPTracker({"box": models["box"]})  # one model: object_name may be None
    unnamed = render_frame(MESHES["box"], np.array([0, 0, 0.35, 1.0, 0, 0, 0]), None)
    assert single.estimate(unnamed).valid


@pytest.mark.parametrize("kwargs, field", [
    ({"max_iterations": 0}, "max_iterations"),
    ({"max_correspondence_distance": -0.01}, "max_correspondence_distance"),
    ({"trim_fraction": 1.5}, "trim_fraction"),
    ({"min_points": 3}, "min_points"),
    ({"max_points": 10}, "max_points"),
    ({"n_hypotheses": 0}, "n_hypotheses"),
])
def test_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=rf"ICPConfig\.{field} must be"):
        ICPConfig(**kwargs)


def test_hypotheses_and_surface_sampling():
    q = orientation_hypotheses(24)
    assert q.shape == (24, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    np.testing.assert_array_equal(q[0], [1.0, 0.0, 0.0, 0.0])
    ang = np.degrees(angular_error(q[:, None, :], q[None, :, :]))
    np.fill_diagonal(ang, 180.0)
    assert ang.min() > 20.0             # well spread: no two hypotheses nearly equal
    # every rotation is within ~80 deg of some hypothesis
    probe = random_quaternion(np.random.default_rng(0), 500)
    assert np.degrees(angular_error(probe[:, None, :], q[None])).min(axis=1).max() < 80.0
    box = MESHES["box"]
    p1, n1 = sample_surface(box.vertices, box.faces, 500, np.random.default_rng(7))
    p2, _ = sample_surface(box.vertices, box.faces, 500, np.random.default_rng(7))
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_allclose(np.linalg.norm(n1, axis=1), 1.0)
    on_face = np.isclose(np.abs(p1), [0.03, 0.02, 0.015], atol=1e-9).any(axis=1)
    assert on_face.all()
    assert np.all(np.abs(p1) <= np.array([0.03, 0.02, 0.015]) + 1e-12)
    outward = np.sum(n1 * p1, axis=1)
    assert np.all(outward > 0.0)


def test_tracker_appearance_check_turns_a_flipped_track_around():
    """Started on the turned-over scissors (a pose the geometry fits as well as the truth), the plain
    tracker keeps it; with the appearance check the colours turn the track to the true face, and
    the next frame's track starts from there."""
    import gymnasium as gym

    import vihope_env  # noqa: F401
    from vihope.geometry import quat_from_axis_angle, quat_multiply
    from vihope.metrics import angular_error_deg
    from vihope_env.estimators import make_icp_tracker
    from vihope_env.frames import frame_from_obs

    env = gym.make("ViHOPE-InHand-v0", object_name="scissors", image_size=(128, 128))
    obs, info = env.reset(seed=3)
    zero = np.zeros(env.action_space.shape, np.float32)
    frames = []
    for _ in range(6):
        obs, _, _, _, info = env.step(zero)
        frames.append((frame_from_obs(obs, info), info["object_pose"]))
    env.close()
    (frame, truth), (next_frame, next_truth) = frames[-2], frames[-1]
    turned_over = np.concatenate([truth[:3], quat_multiply(truth[3:], quat_from_axis_angle(np.array([1.0, 0, 0]),
                                                                                           np.pi))])
    plain, colored = make_icp_tracker(["scissors"], appearance=False), make_icp_tracker(["scissors"])
    stuck = plain.estimate(frame, init_pose=turned_over)
    fixed = colored.estimate(frame, init_pose=turned_over)
    assert angular_error_deg(truth[None, 3:], stuck.pose[None, 3:])[0] > 170
    assert angular_error_deg(truth[None, 3:], fixed.pose[None, 3:])[0] < 3
    assert angular_error_deg(next_truth[None, 3:], colored.estimate(next_frame).pose[None, 3:])[0] < 3
    with pytest.raises(ValueError, match="appearance must be"):
        make_icp_tracker(["scissors"], appearance="yes")
    with pytest.raises(ValueError, match="AppearanceCheck"):
        ICPTracker({"scissors": (np.zeros((10, 3)), np.ones((10, 3)))}, appearance=object())
