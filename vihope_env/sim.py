"""Physics of the hand holding one object: ``SimConfig`` and ``InHandSim``.

``InHandSim`` compiles the scene once with plain MuJoCo, caches every id it needs, and exposes a
small API: ``reset(rng)`` (appearance randomisation, object placed in the hand, scripted grasp:
close until contact, then squeeze), ``set_targets`` + ``step`` (one control step = ``n_substeps``
``mj_step``), and world-frame read-outs (object, pads, camera, wrist). Poses are position (m) +
wxyz quaternion (7,); matrices are 4x4 homogeneous.

Run ``python -m vihope_env.sim`` for the median wall time of one control step.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from vihope.geometry import matrix_to_quat, pose_to_matrix
from vihope_env.fastgeom import canonical_quat
from vihope_env.hand import constants as HC
from vihope_env.hand import contacts
from vihope_env.hand.grasp import GraspPlanner
from vihope_env.hand.hand_mjcf import MENAGERIE_MODEL
from vihope_env.objects.spec import ObjectSpec
from vihope_env.scene import (CAMERA_NAME, OBJECT_BODY, SceneConfig, SceneIds, appearance_fields, build_scene,
                              home_wrist_pose, randomize_appearance, set_appearance_fields)
from vihope_env.sim_config import SimConfig
from vihope_env.step_kernels import object_dropped, object_offset_in_palm, substep_wrist_poses

__all__ = ["SimConfig", "InHandSim"]

_BADQPOS, _BADQVEL, _BADQACC = (int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                                   mujoco.mjtWarning.mjWARN_BADQACC))

# Extra object damping while the fingers close (translation N s/m, rotation N m s/rad).
_CLOSE_DAMPING = np.array([2.0, 2.0, 2.0, 0.01, 0.01, 0.01])


class InHandSim:
    """The hand + object + scene physics, compiled once.

    Attributes:
        model, data: the MuJoCo model and data.
        object_body_id, object_geom_ids (the object's collision + visual geoms), hand_geom_ids (every
        geom of the hand, visual ones included), pad_site_ids (12, ``PAD_NAMES`` order; empty for a
        Menagerie hand whose links were not found), camera_id, actuator_ids (16, ``JOINT_NAMES``
        order), mocap_id, palm_body_id.
    """

    def __init__(self, obj: ObjectSpec, sim_config: SimConfig = SimConfig(),
                 scene_config: SceneConfig = SceneConfig(), menagerie_path: str | None = None) -> None:
        self.spec, self.config, self.scene_config = obj, sim_config, scene_config
        root = build_scene(obj, sim_config.hand_config(), scene_config, menagerie_path)
        self.model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
        sim_config.apply_options(self.model.opt)
        self.data = mujoco.MjData(self.model)
        self._cache_ids(menagerie_path is not None)
        self.scene_ids = SceneIds.from_model(self.model, scene_config)
        self._home_wrist_pose = home_wrist_pose(scene_config)
        self._grasp_targets = self.planner.open_targets.copy()
        self._target_ctrl = self._grasp_targets.copy()
        self._target_wrist = self._home_wrist_pose.copy()
        self._held_offset = np.zeros(3)
        self._substep_fractions = np.arange(1, sim_config.n_substeps + 1) / sim_config.n_substeps
        self._object_gravcomp = float(sim_config.object_gravcomp)
        self.model.body_gravcomp[self.object_body_id] = self._object_gravcomp
        self._object_damping0 = self.model.dof_damping[self._object_dof].copy()
        mujoco.mj_forward(self.model, self.data)

    # ----- construction ------------------------------------------------------------------------
    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise ValueError(f"{kind.name} {name!r} not found in the compiled scene; was it built by build_scene?")
        return i

    def _cache_ids(self, menagerie: bool) -> None:
        m, o = self.model, mujoco.mjtObj
        self.object_body_id = self._id(o.mjOBJ_BODY, OBJECT_BODY)
        free_joint = int(m.body_jntadr[m.body_parentid[self.object_body_id]])
        self._object_qpos = int(m.jnt_qposadr[free_joint])
        dof = int(m.jnt_dofadr[free_joint])
        self._object_dof = slice(dof, dof + 6)
        self.object_geom_ids = np.flatnonzero(m.geom_bodyid == self.object_body_id)
        prefix = f"{MENAGERIE_MODEL}/" if menagerie else ""
        self.palm_body_id = self._id(o.mjOBJ_BODY, prefix + "palm")
        root_body = int(m.body_parentid[self.palm_body_id]) if menagerie else self.palm_body_id
        self.hand_body_ids = np.array([b for b in range(m.nbody) if _in_subtree(m, b, root_body)])
        self.hand_geom_ids = np.flatnonzero(np.isin(m.geom_bodyid, self.hand_body_ids))
        self._body_finger = contacts.body_finger_index(m, self.hand_body_ids, self.palm_body_id)
        hand_joint = int(m.body_jntadr[root_body])
        self._hand_root_qpos = int(m.jnt_qposadr[hand_joint])
        self._hand_root_dof = int(m.jnt_dofadr[hand_joint])
        if menagerie:
            from vihope_env.hand.hand_mjcf import menagerie_names
            joints, actuators = menagerie_names()
        else:
            joints, actuators = HC.JOINT_NAMES, HC.ACTUATOR_NAMES
        joint_ids = np.array([self._id(o.mjOBJ_JOINT, j) for j in joints])
        self.finger_qpos_adr = m.jnt_qposadr[joint_ids].copy()
        self.actuator_ids = np.array([self._id(o.mjOBJ_ACTUATOR, a) for a in actuators])
        if not np.array_equal(self.actuator_ids, np.arange(self.actuator_ids[0], self.actuator_ids[0] + 16)):
            raise ValueError(f"finger actuators must be contiguous in JOINT_NAMES order, got ids {self.actuator_ids}")
        sites = [mujoco.mj_name2id(m, o.mjOBJ_SITE, prefix + s) for s in HC.PAD_SITE_NAMES]
        self.pad_site_ids = np.array([s for s in sites if s >= 0], dtype=int)
        if 0 < len(self.pad_site_ids) < len(HC.PAD_SITE_NAMES):
            raise ValueError(f"found {len(self.pad_site_ids)} of the 12 pad sites; expected all or none")
        self.camera_id = self._id(o.mjOBJ_CAMERA, CAMERA_NAME)
        self.mocap_id = int(m.body_mocapid[self._id(o.mjOBJ_BODY, HC.WRIST_MOCAP_BODY)])
        c, a0 = self.config, int(self.actuator_ids[0])
        vertices = np.concatenate([np.asarray(p.vertices) for p in self.spec.collision_parts])
        self.planner = GraspPlanner(vertices, self.spec.symmetry.axis, m.actuator_ctrlrange[self.actuator_ids],
                                    c.squeeze, c.position_noise, c.rotation_noise_deg)
        # Views into data for the hot loop (valid for the lifetime of self.data).
        self._ctrl = self.data.ctrl[a0:a0 + 16]
        self._mocap_pos = self.data.mocap_pos[self.mocap_id]
        self._mocap_quat = self.data.mocap_quat[self.mocap_id]
        self._warning_counts = self.data.warning.number   # a live view, read every step
        self._ctrl_lo = m.actuator_ctrlrange[self.actuator_ids, 0].copy()
        self._ctrl_hi = m.actuator_ctrlrange[self.actuator_ids, 1].copy()

    # ----- properties --------------------------------------------------------------------------
    @property
    def grasp_targets(self) -> np.ndarray:
        """(16,) finger targets (rad) of the closed grasp found at the last reset."""
        return self._grasp_targets.copy()

    @property
    def home_wrist_pose(self) -> np.ndarray:
        """(7,) world pose of the palm frame at home."""
        return self._home_wrist_pose.copy()

    @property
    def finger_actuator_ids(self) -> np.ndarray:
        """(16,) actuator ids, ``JOINT_NAMES`` order (same as ``actuator_ids``)."""
        return self.actuator_ids

    @property
    def finger_ctrl_range(self) -> np.ndarray:
        """(16, 2) lower/upper finger targets (rad), ``JOINT_NAMES`` order."""
        return np.stack([self._ctrl_lo, self._ctrl_hi], axis=1)

    @property
    def control_dt(self) -> float:
        """Simulated seconds per control step."""
        return self.config.control_dt

    # ----- episode -----------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        """New episode: appearance, object pose in the hand, pre-grasp, close, squeeze, settle.

        The fingers close (first the proximal links, then all) with the object weightless and
        damped, for ``close_time``; the grasp targets are then the contact configuration plus
        ``squeeze``; gravity is restored and the grasp settles for ``settle_time``. Deterministic
        given ``rng``'s state (same seed -> bit-identical ``qpos``).
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}; "
                             "use np.random.default_rng(seed)")
        m, d, c, home = self.model, self.data, self.config, self._home_wrist_pose
        mujoco.mj_resetData(m, d)
        randomize_appearance(m, self.scene_ids, self.scene_config, rng)
        t_world_palm = pose_to_matrix(home)
        t_palm_obj, pregrasp, preclose = self.planner.sample_grasp(rng)
        d.qpos[self._hand_root_qpos:self._hand_root_qpos + 7] = home
        self._mocap_pos[:], self._mocap_quat[:] = home[:3], home[3:]
        d.qpos[self.finger_qpos_adr] = pregrasp
        t_world_obj = t_world_palm @ t_palm_obj
        self._place_object(t_world_obj, t_world_palm[:3, 0])
        m.body_gravcomp[self.object_body_id] = 1.0
        m.dof_damping[self._object_dof] = self._object_damping0 + _CLOSE_DAMPING
        n_close = max(2, int(round(c.close_time / c.timestep)))
        self._ctrl[:] = preclose
        mujoco.mj_step(m, d, nstep=n_close // 2)
        self._ctrl[:] = self.planner.close_targets
        mujoco.mj_step(m, d, nstep=n_close - n_close // 2)
        self._grasp_targets = self.planner.squeeze_targets(d.qpos[self.finger_qpos_adr])
        m.body_gravcomp[self.object_body_id] = self._object_gravcomp
        m.dof_damping[self._object_dof] = self._object_damping0
        self._ctrl[:] = self._grasp_targets
        n_settle = int(round(c.settle_time / c.timestep))
        if n_settle:
            mujoco.mj_step(m, d, nstep=n_settle)
        d.time = 0.0
        self._target_ctrl, self._target_wrist = self._grasp_targets.copy(), home.copy()
        mujoco.mj_kinematics(m, d)
        self._held_offset = self._object_offset_in_palm()

    def _place_object(self, t_world_obj: np.ndarray, push_dir: np.ndarray) -> None:
        """Put the object at ``t_world_obj``, then move it along ``push_dir`` (the palm normal) in
        2 mm steps until it no longer penetrates the open hand (at most 3 cm)."""
        m, d, a = self.model, self.data, self._object_qpos
        d.qpos[a:a + 3] = t_world_obj[:3, 3]
        d.qpos[a + 3:a + 7] = matrix_to_quat(t_world_obj[:3, :3])
        for _ in range(15):
            mujoco.mj_forward(m, d)
            if contacts.deepest_penetration(m, d, self.object_body_id, self._body_finger) > -0.001:
                break
            d.qpos[a:a + 3] += 0.002 * push_dir

    def set_targets(self, finger_targets: np.ndarray, wrist_pose: np.ndarray) -> None:
        """Set the 16 finger position targets (rad, clipped to ``finger_ctrl_range``) and the wrist's
        target world pose (7,) (the palm frame; the hand follows it through a stiff weld)."""
        f = np.asarray(finger_targets, dtype=np.float64)
        w = np.array(wrist_pose, dtype=np.float64)
        if f.shape != (16,) or w.shape != (7,) or not (np.isfinite(f).all() and np.isfinite(w).all()):
            raise ValueError("expected 16 finite finger targets (rad) and a finite (7,) wrist pose "
                             f"(x, y, z, qw, qx, qy, qz); got shapes {f.shape} and {w.shape}")
        norm = math.sqrt(float(w[3:] @ w[3:]))
        if norm < 1e-9:
            raise ValueError("wrist_pose quaternion has zero norm; expected a unit (w, x, y, z) quaternion")
        w[3:] *= (1.0 if float(w[3:] @ self._mocap_quat) >= 0 else -1.0) / norm  # shortest path
        self._target_ctrl = np.minimum(np.maximum(f, self._ctrl_lo), self._ctrl_hi)
        self._target_wrist = w

    def step(self) -> None:
        """One control step of ``n_substeps`` ``mj_step`` calls. The finger targets apply at once
        (the position servos are smooth by themselves); the wrist target is reached by interpolating
        the mocap pose over the substeps (no jerk at control-step boundaries). Kinematics are
        recomputed at the end so every read-out matches the final ``qpos``."""
        m, d = self.model, self.data
        self._ctrl[:] = self._target_ctrl
        pos_view, quat_view = self._mocap_pos, self._mocap_quat
        poses = substep_wrist_poses(pos_view, quat_view, self._target_wrist, self._substep_fractions)  # nlerp
        for pose in poses:
            pos_view[:] = pose[:3]
            quat_view[:] = pose[3:]
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)

    # ----- read-outs ---------------------------------------------------------------------------
    def object_pose_world(self) -> np.ndarray:
        """(7,) world pose of the object frame (its centre of mass), canonical quaternion."""
        q = self.data.qpos[self._object_qpos:self._object_qpos + 7].copy()
        q[3:] = canonical_quat(q[3:])
        return q

    def wrist_pose_world(self) -> np.ndarray:
        """(7,) actual world pose of the palm frame (it lags the wrist target slightly)."""
        b = self.palm_body_id
        return np.concatenate([self.data.xpos[b], canonical_quat(self.data.xquat[b])])

    def pad_poses_world(self) -> np.ndarray:
        """(12, 4, 4) world poses of the pad sites (sensing-face centre, +z outward normal)."""
        ids = self.pad_site_ids
        t = np.zeros((len(ids), 4, 4))
        t[:, :3, :3] = self.data.site_xmat[ids].reshape(-1, 3, 3)
        t[:, :3, 3] = self.data.site_xpos[ids]
        t[:, 3, 3] = 1.0
        return t

    def camera_pose_world(self) -> np.ndarray:
        """(4, 4) world pose of camera "main" in MuJoCo's convention (x right, y up, z back)."""
        t = np.eye(4)
        t[:3, :3] = self.data.cam_xmat[self.camera_id].reshape(3, 3)
        t[:3, 3] = self.data.cam_xpos[self.camera_id]
        return t

    def hand_qpos(self) -> np.ndarray:
        """(16,) finger joint angles (rad), ``JOINT_NAMES`` order."""
        return self.data.qpos[self.finger_qpos_adr].copy()

    def grasp_center_world(self) -> np.ndarray:
        """(3,) world position of the palm's nominal grasp centre (``GRASP_CENTER_IN_PALM``)."""
        b = self.palm_body_id
        return self.data.xpos[b] + self.data.xmat[b].reshape(3, 3) @ HC.GRASP_CENTER_IN_PALM

    def _object_offset_in_palm(self) -> np.ndarray:
        """(3,) object centre minus the palm's grasp centre, in the palm frame (m)."""
        d, b, a = self.data, self.palm_body_id, self._object_qpos
        return object_offset_in_palm(d.qpos[a:a + 3], d.xpos[b], d.xmat[b], HC.GRASP_CENTER_IN_PALM)

    def object_dropped(self) -> bool:
        """True when the object's centre is farther than ``drop_distance`` from where the palm held
        it when the episode started (measured in the palm frame, so long objects held off-centre are
        not "dropped"), or has fallen below the hand (lower than every hand geom by more than its
        radius)."""
        d, b, a = self.data, self.palm_body_id, self._object_qpos
        return bool(object_dropped(d.qpos[a:a + 3], d.xpos[b], d.xmat[b], HC.GRASP_CENTER_IN_PALM, self._held_offset,
                                   self.config.drop_distance, d.geom_xpos, self.hand_geom_ids, self.spec.radius))

    def bad_state_warnings(self) -> int:
        """How many NaN/inf/huge-state warnings MuJoCo has counted (it resets the state on each)."""
        w = self._warning_counts
        return int(w[_BADQPOS]) + int(w[_BADQVEL]) + int(w[_BADQACC])

    def is_unstable(self) -> bool:
        """True on NaN/inf in qpos/qvel, or any |qvel| entry above ``max_speed``."""
        qpos, qvel = self.data.qpos, self.data.qvel
        # One reduction each: a sum is non-finite on any NaN/inf entry (or on entries near 1e308,
        # unstable too); max/min propagate NaN, and ``not <=`` is True for it.
        if not math.isfinite(qpos.sum()):
            return True
        limit = self.config.max_speed
        return not (qvel.max() <= limit and -qvel.min() <= limit)

    def finger_contacts(self) -> dict[str, int]:
        """Object contacts per finger and with the palm (keys ``FINGER_NAMES`` + ``"palm"``)."""
        n = contacts.finger_contact_counts(self.model, self.data, self.object_body_id, self._body_finger)
        return dict(zip((*HC.FINGER_NAMES, "palm"), (int(v) for v in n)))

    def pad_contacts(self) -> np.ndarray:
        """(12,) MuJoCo contacts of the object lying on each pad's sensing face (``PAD_NAMES`` order)."""
        return contacts.pad_contact_counts(self.model, self.data, self.object_body_id, self.pad_site_ids)

    # ----- state -------------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue this episode bit for bit (physics, appearance, targets)."""
        d = self.data
        state = {k: getattr(d, k).copy() for k in _STATE_FIELDS}
        state.update(time=float(d.time), grasp_targets=self._grasp_targets.copy(),
                     target_ctrl=self._target_ctrl.copy(), target_wrist=self._target_wrist.copy(),
                     held_offset=self._held_offset.copy(),
                     appearance=appearance_fields(self.model, self.scene_ids))
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` of a sim built with the same object and configs."""
        d = self.data
        if np.shape(state.get("qpos")) != d.qpos.shape:
            raise ValueError(f"state qpos has shape {np.shape(state.get('qpos'))}, expected {d.qpos.shape}: "
                             "restore states only into a sim built with the same object and configs")
        for k in _STATE_FIELDS:
            getattr(d, k)[:] = state[k]
        d.time = state["time"]
        self._grasp_targets = np.array(state["grasp_targets"], dtype=np.float64)
        self._target_ctrl = np.array(state["target_ctrl"], dtype=np.float64)
        self._target_wrist = np.array(state["target_wrist"], dtype=np.float64)
        self._held_offset = np.array(state["held_offset"], dtype=np.float64)
        set_appearance_fields(self.model, self.scene_ids, state["appearance"])
        mujoco.mj_forward(self.model, d)  # also places the (re-randomised) lights for rendering
        d.qacc_warmstart[:] = state["qacc_warmstart"]


_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")


def _in_subtree(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return False


def benchmark(object_name: str = "mustard_bottle", n_steps: int = 200, seed: int = 0,
              config: SimConfig = SimConfig()) -> dict[str, float]:
    """Median / 90th-percentile wall time and median CPU time (ms) of one control step (set_targets +
    step) along a default trajectory."""
    import time

    from vihope_env.objects.spec import load_object
    from vihope_env.trajectory import InHandTrajectory, TrajectoryConfig

    sim = InHandSim(load_object(object_name), config)
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    traj = InHandTrajectory.sample(rng, TrajectoryConfig(n_steps=n_steps), sim.home_wrist_pose,
                                   sim.grasp_targets, sim.finger_ctrl_range)
    wall, cpu = np.empty(n_steps), np.empty(n_steps)
    for k in range(n_steps):
        fingers, wrist = traj.targets(k)
        t0, c0 = time.perf_counter(), time.process_time()
        sim.set_targets(fingers, wrist)
        sim.step()
        wall[k], cpu[k] = time.perf_counter() - t0, time.process_time() - c0
    return {"median_ms": float(np.median(wall) * 1e3), "p90_ms": float(np.percentile(wall, 90) * 1e3),
            "cpu_median_ms": float(np.median(cpu) * 1e3), "dropped": float(sim.object_dropped())}


if __name__ == "__main__":  # pragma: no cover - manual benchmark
    import argparse

    from vihope_env.objects.ycb_catalog import default_object_names

    parser = argparse.ArgumentParser(description="Median wall time of one InHandSim control step.")
    parser.add_argument("--objects", default=",".join(default_object_names()))
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    medians = []
    for name in args.objects.split(","):
        r = benchmark(name, args.steps)
        medians.append(r["median_ms"])
        print(f"{name:20s} median {r['median_ms']:.3f} ms/control step  p90 {r['p90_ms']:.3f}  "
              f"cpu median {r['cpu_median_ms']:.3f}  dropped={bool(r['dropped'])}")
    print(f"all objects: median of medians {np.median(medians):.3f} ms/control step "
          f"({SimConfig().n_substeps} x {SimConfig().timestep * 1e3:.1f} ms substeps)")
