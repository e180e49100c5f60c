"""InHandSim: building every default object, the scripted grasp, determinism, drop and instability
detection, read-out frames, state round trips and config validation."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest

from vihope.geometry import quat_from_axis_angle, quat_multiply, quat_to_matrix
from vihope_env.hand import constants as HC
from vihope_env.hand.hand_mjcf import HandConfig, build_hand
from vihope_env.objects.spec import load_object
from vihope_env.objects.ycb_catalog import default_object_names
from vihope_env.scene import SceneConfig, build_scene
from vihope_env.sim import InHandSim, SimConfig
from vihope_env.trajectory import InHandTrajectory, TrajectoryConfig

_SIMS: dict[str, InHandSim] = {}


def _sim(name: str) -> InHandSim:
    """One sim per object for the whole module (building one takes ~0.1 s)."""
    if name not in _SIMS:
        _SIMS[name] = InHandSim(load_object(name))
    return _SIMS[name]


def _offset_in_palm(sim: InHandSim) -> np.ndarray:
    """Object centre relative to the palm's grasp centre, in the palm frame (m)."""
    r_palm = quat_to_matrix(sim.wrist_pose_world()[3:])
    return r_palm.T @ (sim.object_pose_world()[:3] - sim.grasp_center_world())


def _fingers_touching(sim: InHandSim) -> int:
    per_finger = sim.pad_contacts().reshape(4, 3).sum(axis=1)
    return int(np.count_nonzero(per_finger))


@pytest.mark.parametrize("name", default_object_names())
def test_every_default_object_is_grasped_and_held(name):
    """Over 3 seeds: >= 2 grasps touch the object with the pads of >= 2 fingers, and every grasp
    keeps the object within drop_distance over a short default trajectory."""
    sim = _sim(name)
    good_grasps = 0
    for seed in range(3):
        rng = np.random.default_rng(seed)
        sim.reset(rng)
        good_grasps += _fingers_touching(sim) >= 2
        assert not sim.object_dropped()
        traj = InHandTrajectory.sample(rng, TrajectoryConfig(n_steps=25), sim.home_wrist_pose,
                                       sim.grasp_targets, sim.finger_ctrl_range)
        start = _offset_in_palm(sim)
        for k in range(traj.n_steps):
            sim.set_targets(*traj.targets(k))
            sim.step()
            assert not sim.is_unstable()
            moved = np.linalg.norm(_offset_in_palm(sim) - start)
            assert moved < sim.config.drop_distance, f"seed {seed} step {k}: object moved {moved:.3f} m in the palm"
        assert not sim.object_dropped()
    assert good_grasps >= 2, f"only {good_grasps}/3 grasps touch the object with >= 2 fingers' pads"


def test_same_seed_gives_bit_identical_qpos():
    runs = []
    for sim in (_sim("tuna_fish_can"), InHandSim(load_object("tuna_fish_can"))):
        rng = np.random.default_rng(123)
        sim.reset(rng)
        traj = InHandTrajectory.sample(rng, TrajectoryConfig(n_steps=20), sim.home_wrist_pose,
                                       sim.grasp_targets, sim.finger_ctrl_range)
        for k in range(20):
            sim.set_targets(*traj.targets(k))
            sim.step()
        runs.append(sim.data.qpos.copy())
    assert np.array_equal(runs[0], runs[1])
    sim = _sim("tuna_fish_can")
    sim.reset(np.random.default_rng(124))
    assert not np.array_equal(sim.data.qpos, runs[0])


def test_opening_the_fingers_palm_down_drops_the_object():
    sim = _sim("pudding_box")
    sim.reset(np.random.default_rng(1))
    assert not sim.object_dropped()
    home = sim.home_wrist_pose
    # Turn the palm normal (palm x) from toward the camera to straight down.
    palm_x = quat_to_matrix(home[3:])[:, 0]
    axis = np.cross(palm_x, [0.0, 0.0, -1.0])
    angle = np.arccos(np.clip(palm_x @ [0.0, 0.0, -1.0], -1, 1))
    down = np.concatenate([home[:3], quat_multiply(quat_from_axis_angle(axis, angle), home[3:])])
    open_fingers = sim.finger_ctrl_range[:, 0].copy()
    open_fingers[12] = sim.grasp_targets[12]  # keep the thumb opposed; it no longer holds anything
    dropped = False
    for k in range(60):
        u = min(1.0, k / 10)
        sim.set_targets(open_fingers if k >= 10 else sim.grasp_targets, home + u * (down - home))
        sim.step()
        if sim.object_dropped():
            dropped = True
            break
    assert dropped


def test_is_unstable_detects_nan_and_runaway_velocity():
    sim = _sim("gelatin_box")
    sim.reset(np.random.default_rng(0))
    assert not sim.is_unstable()
    saved = sim.data.qvel.copy()
    sim.data.qvel[3] = np.nan
    assert sim.is_unstable()
    sim.data.qvel[:] = saved
    sim.data.qvel[0] = 10 * sim.config.max_speed
    assert sim.is_unstable()
    sim.data.qvel[0] = -10 * sim.config.max_speed       # either direction
    assert sim.is_unstable()
    sim.data.qvel[:] = saved
    sim.data.qpos[2] = np.nan
    assert sim.is_unstable()
    sim.data.qpos[2] = 0.0
    sim.data.qpos[0] = np.inf
    assert sim.is_unstable()
    sim.reset(np.random.default_rng(0))
    assert not sim.is_unstable()


def test_state_round_trip_continues_bit_identically():
    sim = _sim("mustard_bottle")
    rng = np.random.default_rng(7)
    sim.reset(rng)
    traj = InHandTrajectory.sample(rng, TrajectoryConfig(n_steps=10), sim.home_wrist_pose, sim.grasp_targets,
                                   sim.finger_ctrl_range)
    for k in range(5):
        sim.set_targets(*traj.targets(k))
        sim.step()
    state = sim.get_state()
    rgba = sim.model.mat_rgba.copy()

    def finish() -> np.ndarray:
        for k in range(5, 10):
            sim.set_targets(*traj.targets(k))
            sim.step()
        return sim.data.qpos.copy()

    first = finish()
    sim.reset(np.random.default_rng(99))  # scramble physics and appearance
    sim.set_state(state)
    assert np.array_equal(sim.model.mat_rgba, rgba)
    assert np.array_equal(finish(), first)
    with pytest.raises(ValueError, match="same object and configs"):
        sim.set_state({**state, "qpos": np.zeros(3)})


def test_readout_frames_are_consistent():
    sim = _sim("tomato_soup_can")
    sim.reset(np.random.default_rng(3))
    pads = sim.pad_poses_world()
    assert pads.shape == (12, 4, 4)
    rot = pads[:, :3, :3]
    assert np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    # Pads in contact face the object: their +z normal points toward its centre.
    obj = sim.object_pose_world()
    touching = np.flatnonzero(sim.pad_contacts())
    assert len(touching) >= 2
    for p in touching:
        assert (obj[:3] - pads[p, :3, 3]) @ pads[p, :3, 2] > 0.0
    cam = sim.camera_pose_world()
    view = -cam[:3, 2]  # MuJoCo cameras look down -z
    to_hand = sim.grasp_center_world() - cam[:3, 3]
    assert view @ to_hand / np.linalg.norm(to_hand) > 0.95
    assert 0.3 < np.linalg.norm(to_hand) < 0.6
    assert np.allclose(sim.finger_ctrl_range, HC.JOINT_RANGES)
    assert sim.hand_qpos().shape == (16,)
    assert np.linalg.norm(sim.wrist_pose_world()[:3] - sim.home_wrist_pose[:3]) < 0.01
    assert abs(np.linalg.norm(obj[3:]) - 1.0) < 1e-9 and obj[3] >= 0.0


def test_wrist_follows_its_target():
    sim = _sim("foam_brick")
    sim.reset(np.random.default_rng(0))
    target = sim.home_wrist_pose
    target[:3] += [0.02, 0.0, 0.01]
    for _ in range(10):
        sim.set_targets(sim.grasp_targets, target)
        sim.step()
    assert np.linalg.norm(sim.wrist_pose_world()[:3] - target[:3]) < 0.003


def test_bad_inputs_raise():
    sim = _sim("banana")
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        sim.reset(0)
    with pytest.raises(ValueError, match="16 finite finger targets"):
        sim.set_targets(np.zeros(15), sim.home_wrist_pose)
    with pytest.raises(ValueError, match="16 finite finger targets"):
        sim.set_targets(np.full(16, np.nan), sim.home_wrist_pose)
    with pytest.raises(ValueError, match="zero norm"):
        sim.set_targets(np.zeros(16), np.zeros(7))


@pytest.mark.parametrize("kwargs, match", [
    ({"timestep": 0.0}, r"SimConfig\.timestep must be a number in \[0.0001, 0.02\], got 0.0"),
    ({"n_substeps": 0}, r"SimConfig\.n_substeps must be an integer"),
    ({"n_substeps": 2.5}, r"SimConfig\.n_substeps must be an integer"),
    ({"object_gravcomp": 1.5}, r"SimConfig\.object_gravcomp must be a number in \[0.0, 1.0\]"),
    ({"integrator": "verlet"}, r"SimConfig\.integrator must be one of"),
    ({"cone": "round"}, r"SimConfig\.cone must be one of"),
    ({"drop_distance": -1.0}, r"SimConfig\.drop_distance"),
    ({"finger_kp": -3.0}, r"SimConfig\.finger_kp must be in"),
    ({"condim": 2}, r"SimConfig\.condim must be one of"),
    ({"noslip_iterations": -1}, r"SimConfig\.noslip_iterations"),
    ({"multiccd": 1}, r"SimConfig\.multiccd must be a bool, got 1"),
])
def test_sim_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimConfig(**kwargs)


def test_sim_config_control_dt_is_in_the_documented_band():
    assert 0.04 <= SimConfig().control_dt <= 0.05


@pytest.mark.parametrize("kwargs, match", [
    ({"camera_distance": 0.0}, r"SceneConfig\.camera_distance"),
    ({"camera_fovy_deg": 200.0}, r"SceneConfig\.camera_fovy_deg"),
    ({"grasp_center": (0.0, 0.0)}, r"SceneConfig\.grasp_center"),
    ({"table_height": 0.29}, r"SceneConfig\.table_height"),
    ({"shadows": 1}, r"SceneConfig\.shadows must be a bool"),
])
def test_scene_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SceneConfig(**kwargs)


def test_hand_config_validation_and_standalone_hand_compiles():
    with pytest.raises(ValueError, match=r"HandConfig\.solimp"):
        HandConfig(solimp=(0.99, 0.9, 0.001))
    root = build_hand()
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    assert model.nu == 16 and model.nmocap == 1
    assert [model.actuator(i).name for i in range(16)] == list(HC.ACTUATOR_NAMES)
    for name in HC.PAD_SITE_NAMES:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0
    assert HC.PAD_HALF_SIZES.shape == (12, 2) and np.all(HC.PAD_HALF_SIZES > 0.005)


def test_appearance_randomisation_changes_only_with_the_flag():
    spec = load_object("gelatin_box")
    fixed = InHandSim(spec, scene_config=SceneConfig(randomize_background=False, randomize_lighting=False))
    before = (fixed.model.mat_rgba.copy(), fixed.model.light_pos.copy())
    fixed.reset(np.random.default_rng(5))
    assert np.array_equal(fixed.model.mat_rgba, before[0]) and np.array_equal(fixed.model.light_pos, before[1])
    sim = _sim("gelatin_box")
    sim.reset(np.random.default_rng(5))
    a = sim.model.mat_rgba.copy()
    sim.reset(np.random.default_rng(6))
    assert not np.array_equal(a, sim.model.mat_rgba)
    # The flags do not change the physics: the same seed gives the same grasp.
    assert np.array_equal(fixed.data.qpos, _qpos_after_reset(spec, 5))


def _qpos_after_reset(spec, seed: int) -> np.ndarray:
    sim = InHandSim(spec)
    sim.reset(np.random.default_rng(seed))
    return sim.data.qpos.copy()


def test_build_scene_has_the_named_parts():
    root = build_scene(load_object("mug"))
    xml = root.to_xml_string()
    for name in ('name="main"', 'name="table"', 'name="wall"', 'name="key_light"', 'name="fill_light"'):
        assert name in xml


def test_menagerie_loader_reports_a_missing_checkout(tmp_path):
    with pytest.raises(FileNotFoundError, match="wonik_allegro/right_hand.xml"):
        InHandSim(load_object("gelatin_box"), menagerie_path=str(tmp_path))


@pytest.mark.skipif(not os.environ.get("VIHOPE_MENAGERIE"),
                    reason="set VIHOPE_MENAGERIE to a mujoco_menagerie checkout")
def test_menagerie_hand_builds_and_grasps():
    sim = InHandSim(load_object("tuna_fish_can"), menagerie_path=os.environ["VIHOPE_MENAGERIE"])
    sim.reset(np.random.default_rng(0))
    assert sim.hand_qpos().shape == (16,)
    assert not sim.is_unstable()


@pytest.mark.slow
def test_drop_rate_sweep_over_default_objects():
    """>= 10 seeds per object, full default trajectory: at most 10 % drops overall, 30 % per object."""
    drops = {}
    for name in default_object_names():
        sim = _sim(name)
        n = 0
        for seed in range(10):
            rng = np.random.default_rng(seed)
            sim.reset(rng)
            traj = InHandTrajectory.sample(rng, TrajectoryConfig(), sim.home_wrist_pose, sim.grasp_targets,
                                           sim.finger_ctrl_range)
            for k in range(traj.n_steps):
                sim.set_targets(*traj.targets(k))
                sim.step()
                if sim.object_dropped() or sim.is_unstable():
                    n += 1
                    break
        drops[name] = n / 10
    assert max(drops.values()) <= 0.3, drops
    assert np.mean(list(drops.values())) <= 0.1, drops
