"""The ViHOPE hand authored in MJCF from primitives: Allegro-like kinematics, 12 tactile pads.

``add_hand(root, config)`` builds the hand into an existing dm_control ``mjcf.RootElement``
(world-level mocap wrist, welded hand, position actuators); ``build_hand(config)`` returns a
stand-alone hand model. Names come from ``vihope_env.hand.constants``.

Frames: see ``constants`` (palm frame: +z along the fingers, +x palm normal, +y toward the index).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from dm_control import mjcf

from vihope_env.hand import constants as C

__all__ = ["HandConfig", "add_hand", "build_hand", "add_menagerie_hand", "menagerie_names", "MENAGERIE_MODEL",
           "HAND_CONTYPE", "HAND_CONAFFINITY", "HAND_CLASS"]

# Collision filtering: hand geoms touch only geoms whose conaffinity has bit 2 (the object).
HAND_CONTYPE = 2
HAND_CONAFFINITY = 0
HAND_CLASS = "hand"

# Rotation taking a pad site's +z (outward normal) to the link's +x (palmar side): +90 deg about y.
_PAD_SITE_QUAT = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)
# Allegro thumb mount (palm frame) and its first link offset.
_THUMB_BASE_POS = (-0.0182, 0.019333, -0.045987)
_THUMB_BASE_QUAT = (0.477714, -0.521334, -0.521334, -0.477714)
_THUMB_PROXIMAL_POS = (-0.027, 0.005, 0.0399)
_FINGER_BASE_QUAT = ((0.999048, -0.0436194, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                     (0.999048, 0.0436194, 0.0, 0.0))
_LINK_MASS = {"base": 0.01, "proximal": 0.04, "medial": 0.03, "distal": 0.02}
_THUMB_MASS = {"base": 0.04, "proximal": 0.01, "medial": 0.04, "distal": 0.03}


def _check_range(name: str, value: float, lo: float, hi: float) -> None:
    if not (lo <= value <= hi) or not math.isfinite(value):
        raise ValueError(f"HandConfig.{name} must be in [{lo}, {hi}], got {value!r}")


@dataclasses.dataclass(frozen=True)
class HandConfig:
    """Physical parameters of the hand.

    Attributes:
        finger_kp: position-actuator stiffness (N m / rad).
        finger_force_limit: actuator torque limit (N m): bounds the squeeze force.
        finger_damping: joint damping (N m s / rad), integrated implicitly.
        finger_armature: joint armature (kg m^2), the reflected rotor inertia of a geared joint.
        friction: sliding friction coefficient of the hand and pad surfaces.
        torsional_friction: torsional friction (m) used when the contact has condim >= 4.
        condim: contact dimensionality of the hand geoms (1, 3, 4 or 6).
        palm_mass: mass of the palm (kg); finger links use fixed Allegro-like masses.
        weld_timeconst: time constant (s) of the wrist weld that drags the hand to the mocap target.
        solimp: contact impedance (dmin, dmax, width) of the hand geoms; close to 1 = little creep,
            so a squeezed object does not slowly slide out of the grasp.
        rgba: colour of the hand links; pads use ``pad_rgba``.
    """

    finger_kp: float = 3.0
    finger_force_limit: float = 0.9
    finger_damping: float = 0.1
    finger_armature: float = 0.002
    friction: float = 1.0
    torsional_friction: float = 0.005
    condim: int = 3
    palm_mass: float = 0.4
    weld_timeconst: float = 0.02
    solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    rgba: tuple[float, float, float, float] = (0.15, 0.15, 0.17, 1.0)
    pad_rgba: tuple[float, float, float, float] = (0.85, 0.85, 0.8, 1.0)

    def __post_init__(self) -> None:
        _check_range("finger_kp", self.finger_kp, 1e-3, 1e3)
        _check_range("finger_force_limit", self.finger_force_limit, 1e-3, 1e3)
        _check_range("finger_damping", self.finger_damping, 0.0, 1e2)
        _check_range("finger_armature", self.finger_armature, 0.0, 1.0)
        _check_range("friction", self.friction, 0.0, 10.0)
        _check_range("torsional_friction", self.torsional_friction, 0.0, 1.0)
        _check_range("palm_mass", self.palm_mass, 1e-3, 10.0)
        _check_range("weld_timeconst", self.weld_timeconst, 1e-3, 1.0)
        if len(self.solimp) != 3 or not (0.0 < self.solimp[0] <= self.solimp[1] < 1.0 and self.solimp[2] > 0):
            raise ValueError(f"HandConfig.solimp must be (dmin, dmax, width) with 0 < dmin <= dmax < 1 and "
                             f"width > 0, got {self.solimp!r}")
        if self.condim not in (1, 3, 4, 6):
            raise ValueError(f"HandConfig.condim must be one of (1, 3, 4, 6), got {self.condim!r}")
        for name in ("rgba", "pad_rgba"):
            value = getattr(self, name)
            if len(value) != 4 or not all(0.0 <= v <= 1.0 for v in value):
                raise ValueError(f"HandConfig.{name} must be 4 values in [0, 1], got {value!r}")


def _add_defaults(root: mjcf.RootElement, config: HandConfig) -> None:
    hand = root.default.add("default", dclass=HAND_CLASS)
    hand.joint.set_attributes(type="hinge", axis=(0, 1, 0), damping=config.finger_damping,
                              armature=config.finger_armature, limited=True)
    hand.geom.set_attributes(contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY, condim=config.condim,
                             friction=(config.friction, config.torsional_friction, 1e-4),
                             solimp=config.solimp, rgba=config.rgba, type="box")
    hand.position.set_attributes(kp=config.finger_kp, forcelimited=True, ctrllimited=True,
                                 forcerange=(-config.finger_force_limit, config.finger_force_limit))
    hand.site.set_attributes(group=4, size=(0.002, 0.002, 0.002), type="box", rgba=(1, 0, 0, 1))


def _add_pad(body: mjcf.Element, pad_index: int, config: HandConfig, collide: bool = False) -> None:
    """A thin pad box on the +x face of a link, and its sensing-face site (+z = outward normal).

    The built-in hand's link colliders already reach the sensing face (one collider per link
    halves the narrow-phase work), so its pads are visual only (0.2 mm proud of the collider);
    ``collide=True`` makes the pad a collider itself (for links whose colliders stop at the face).
    """
    half_length, half_width = C.PAD_HALF_SIZES[pad_index]
    z_center = float(C.PAD_CENTER_Z[pad_index])
    x_face = C.LINK_HALF_THICKNESS + 2.0 * C.PAD_HALF_THICKNESS
    proud = 0.0 if collide else 0.0001
    flags = dict(contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY) if collide else dict(contype=0, conaffinity=0)
    body.add("geom", name=C.PAD_GEOM_NAMES[pad_index], dclass=HAND_CLASS, type="box",
             pos=(C.LINK_HALF_THICKNESS + C.PAD_HALF_THICKNESS + proud, 0.0, z_center),
             size=(C.PAD_HALF_THICKNESS + proud, half_width, half_length), rgba=config.pad_rgba, mass=0.0, **flags)
    body.add("site", name=C.PAD_SITE_NAMES[pad_index], dclass=HAND_CLASS, pos=(x_face, 0.0, z_center),
             quat=_PAD_SITE_QUAT)


def _link_box(body: mjcf.Element, name: str, half_length: float, mass: float, padded: bool = True,
              collide: bool = True) -> None:
    """The link's box; a padded link's box also spans its pad, up to the sensing face. Links that
    (almost) never touch a grasped object are visual only (``collide=False``): fewer narrow-phase tests."""
    extra = C.PAD_HALF_THICKNESS if padded else 0.0
    flags = {} if collide else dict(contype=0, conaffinity=0)
    body.add("geom", name=name, dclass=HAND_CLASS, pos=(extra, 0.0, half_length),
             size=(C.LINK_HALF_THICKNESS + extra, C.LINK_HALF_WIDTH, half_length), mass=mass, **flags)


# The distal collider box runs this far past the tip sphere's centre: one collider per distal link
# (the narrow phase dominates the step time), the rounded tip is drawn by a visual sphere.
_TIP_COLLIDER_EXTRA = 0.8 * C.FINGERTIP_RADIUS


def _add_tip(body: mjcf.Element, name: str, z: float) -> None:
    """Visual rounded fingertip centred at ``z`` on the link axis."""
    body.add("geom", name=f"{name}_visual", dclass=HAND_CLASS, type="sphere", size=(C.FINGERTIP_RADIUS,),
             pos=(0.0, 0.0, z), contype=0, conaffinity=0, mass=0.0)


def _add_finger(palm: mjcf.Element, finger_index: int, config: HandConfig) -> None:
    finger = C.FINGER_NAMES[finger_index]
    joints = C.JOINT_NAMES[4 * finger_index: 4 * finger_index + 4]
    ranges = C.JOINT_RANGES[4 * finger_index: 4 * finger_index + 4]
    base = palm.add("body", name=f"{finger}_base", pos=(0.0, C.FINGER_BASE_Y[finger_index], 0.0),
                    quat=_FINGER_BASE_QUAT[finger_index])
    base.add("joint", name=joints[0], dclass=HAND_CLASS, axis=(0, 0, 1), range=ranges[0])
    # The knuckle touched < 1 % of the steps in 33 default trajectories: visual only.
    _link_box(base, f"{finger}_base_geom", C.ABDUCTION_LINK_LENGTH / 2, _LINK_MASS["base"], padded=False,
              collide=False)
    lengths = (C.PROXIMAL_LENGTH, C.MEDIAL_LENGTH, C.DISTAL_LENGTH)
    parent, offset = base, C.ABDUCTION_LINK_LENGTH
    for k, link in enumerate(C.PAD_LINKS):
        body = parent.add("body", name=f"{finger}_{link}", pos=(0.0, 0.0, offset))
        body.add("joint", name=joints[k + 1], dclass=HAND_CLASS, range=ranges[k + 1])
        collider_length = lengths[k] + (_TIP_COLLIDER_EXTRA if link == "distal" else 0.0)
        _link_box(body, f"{finger}_{link}_geom", collider_length / 2, _LINK_MASS[link])
        _add_pad(body, 3 * finger_index + k, config)
        parent, offset = body, lengths[k]
    _add_tip(parent, f"{finger}_tip", C.DISTAL_LENGTH + 0.002)


def _add_thumb(palm: mjcf.Element, config: HandConfig) -> None:
    joints = C.JOINT_NAMES[12:16]
    ranges = C.JOINT_RANGES[12:16]
    base = palm.add("body", name="thumb_base", pos=_THUMB_BASE_POS, quat=_THUMB_BASE_QUAT)
    base.add("joint", name=joints[0], dclass=HAND_CLASS, axis=(-1, 0, 0), range=ranges[0])
    base.add("geom", name="thumb_base_geom", dclass=HAND_CLASS, size=(0.0179, 0.017, 0.02275),
             pos=(-0.0179, 0.009, 0.0145), mass=_THUMB_MASS["base"])
    rot = base.add("body", name="thumb_proximal", pos=_THUMB_PROXIMAL_POS)
    rot.add("joint", name=joints[1], dclass=HAND_CLASS, axis=(0, 0, 1), range=ranges[1])
    _link_box(rot, "thumb_proximal_geom", C.THUMB_LENGTHS[0] / 2, _THUMB_MASS["proximal"], collide=False)
    _add_pad(rot, 9, config)
    medial = rot.add("body", name="thumb_medial", pos=(0.0, 0.0, C.THUMB_LENGTHS[0]))
    medial.add("joint", name=joints[2], dclass=HAND_CLASS, range=ranges[2])
    _link_box(medial, "thumb_medial_geom", C.THUMB_LENGTHS[1] / 2, _THUMB_MASS["medial"])
    _add_pad(medial, 10, config)
    distal = medial.add("body", name="thumb_distal", pos=(0.0, 0.0, C.THUMB_LENGTHS[1]))
    distal.add("joint", name=joints[3], dclass=HAND_CLASS, range=ranges[3])
    tip_z = C.THUMB_LENGTHS[2] - C.FINGERTIP_RADIUS
    _link_box(distal, "thumb_distal_geom", (tip_z + _TIP_COLLIDER_EXTRA) / 2, _THUMB_MASS["distal"])
    _add_pad(distal, 11, config)
    _add_tip(distal, "thumb_tip", tip_z)


def _add_wrist(root: mjcf.RootElement, hand_body: mjcf.Element, config: HandConfig,
               home_pose: np.ndarray) -> None:
    """Mocap wrist target welded (identity relative pose) to ``hand_body``."""
    root.worldbody.add("body", name=C.WRIST_MOCAP_BODY, mocap=True, pos=home_pose[:3], quat=home_pose[3:])
    root.equality.add("weld", name=C.WRIST_WELD, body1=C.WRIST_MOCAP_BODY, body2=hand_body,
                      relpose=(0, 0, 0, 1, 0, 0, 0), solref=(config.weld_timeconst, 1.0))


def add_hand(root: mjcf.RootElement, config: HandConfig = HandConfig(),
             home_pose: np.ndarray | None = None) -> mjcf.Element:
    """Build the hand into ``root``: palm body (free joint, gravity-compensated), fingers, thumb,
    pads + sites, 16 position actuators (``ACTUATOR_NAMES`` order), mocap wrist and weld.

    Args:
        root: the model to add to (its worldbody gets the palm and the mocap body).
        config: physical parameters.
        home_pose: (7,) initial world pose of the palm frame (position m + wxyz); identity if None.
    Returns:
        The palm body element.
    """
    home = np.array([0, 0, 0, 1, 0, 0, 0], float) if home_pose is None else np.asarray(home_pose, float)
    if home.shape != (7,):
        raise ValueError(f"home_pose must be a (7,) pose (x, y, z, qw, qx, qy, qz), got shape {home.shape}")
    _add_defaults(root, config)
    palm = root.worldbody.add("body", name=C.PALM_BODY, pos=home[:3], quat=home[3:], gravcomp=1.0)
    palm.add("freejoint", name=C.HAND_ROOT_JOINT)
    palm.add("geom", name="palm_geom", dclass=HAND_CLASS, size=C.PALM_HALF_SIZE, pos=C.PALM_CENTER,
             mass=config.palm_mass)
    palm.add("geom", name="wrist_visual", type="cylinder", size=(0.03, 0.03), contype=0, conaffinity=0,
             group=1, pos=(-0.0093, 0.0, -0.125), rgba=config.rgba, mass=0.0)
    palm.add("site", name=C.GRASP_SITE, dclass=HAND_CLASS, pos=C.GRASP_CENTER_IN_PALM)
    for i in range(3):
        _add_finger(palm, i, config)
    _add_thumb(palm, config)
    for body in palm.find_all("body"):
        body.gravcomp = 1.0
    for joint, actuator, rng in zip(C.JOINT_NAMES, C.ACTUATOR_NAMES, C.JOINT_RANGES):
        root.actuator.add("position", name=actuator, joint=joint, dclass=HAND_CLASS, ctrlrange=rng)
    # The thumb base sits inside the palm box: no contacts between adjacent hand parts anyway
    # (hand geoms never collide with each other), so no <exclude> is needed.
    _add_wrist(root, palm, config, home)
    return palm


def build_hand(config: HandConfig = HandConfig()) -> mjcf.RootElement:
    """A stand-alone model holding only the hand (palm frame at the world origin)."""
    root = mjcf.RootElement(model="vihope_hand")
    add_hand(root, config)
    return root


_MENAGERIE_FINGER = {"index": "ff", "middle": "mf", "ring": "rf", "thumb": "th"}
MENAGERIE_MODEL = "allegro_right"  # model name of wonik_allegro/right_hand.xml: the names' prefix


def menagerie_names() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Full joint and actuator names of the attached Menagerie hand, in ``JOINT_NAMES`` order."""
    fingers = [_MENAGERIE_FINGER[f] for f in C.FINGER_NAMES]
    return (tuple(f"{MENAGERIE_MODEL}/{f}j{k}" for f in fingers for k in range(4)),
            tuple(f"{MENAGERIE_MODEL}/{f}a{k}" for f in fingers for k in range(4)))


def add_menagerie_hand(root: mjcf.RootElement, menagerie_path: str | Path, config: HandConfig = HandConfig(),
                       home_pose: np.ndarray | None = None) -> bool:
    """Attach a local Menagerie ``wonik_allegro/right_hand.xml`` instead of the authored hand.

    Its palm frame matches ours (the authored hand follows its kinematics). The free joint goes on
    the attachment frame, the wrist weld on its palm. Pads and pad sites are added to its
    ``ff_/mf_/rf_/th_`` proximal, medial and distal bodies when all of them exist, else skipped;
    there the pads are colliders (the Menagerie link boxes stop at the link face).
    Its joint ranges, masses and meshes are kept; its joints, servos and collision geoms get this
    config's damping, armature, gains, force limit, friction and contact filter.

    Returns:
        True when the 12 pads were added.
    Raises:
        FileNotFoundError: no ``wonik_allegro/right_hand.xml`` under ``menagerie_path``.
    """
    xml = Path(menagerie_path) / "wonik_allegro" / "right_hand.xml"
    if not xml.is_file():
        raise FileNotFoundError(f"Menagerie Allegro hand not found: expected {xml}; pass the root of a "
                                "mujoco_menagerie checkout as menagerie_path, or None for the built-in hand")
    home = np.array([0, 0, 0, 1, 0, 0, 0], float) if home_pose is None else np.asarray(home_pose, float)
    allegro = mjcf.from_path(str(xml))
    allegro.model = MENAGERIE_MODEL
    palm = allegro.find("body", "palm")
    palm.pos, palm.quat = None, None  # the attachment frame carries the pose
    _add_defaults(allegro, config)
    bodies = [allegro.find("body", f"{_MENAGERIE_FINGER[f]}_{link}") for f in C.FINGER_NAMES for link in C.PAD_LINKS]
    pads_added = all(b is not None for b in bodies)
    if pads_added:
        for i, body in enumerate(bodies):
            _add_pad(body, i, config, collide=True)
    collision = allegro.find("default", "collision")
    if collision is not None:
        collision.geom.contype, collision.geom.conaffinity = HAND_CONTYPE, HAND_CONAFFINITY
        collision.geom.set_attributes(friction=(config.friction, config.torsional_friction, 1e-4),
                                      solimp=config.solimp, condim=config.condim)
    top = allegro.find("default", MENAGERIE_MODEL)
    if top is not None:  # our servo and joint settings: stable at this module's 8 ms timestep
        top.joint.set_attributes(damping=config.finger_damping, armature=config.finger_armature)
        top.position.set_attributes(kp=config.finger_kp, forcelimited=True,
                                    forcerange=(-config.finger_force_limit, config.finger_force_limit))
    frame = root.attach(allegro)
    frame.pos, frame.quat = home[:3], home[3:]
    frame.add("freejoint", name=C.HAND_ROOT_JOINT)
    for body in allegro.find_all("body"):  # the attachment frame itself is mass-less
        body.gravcomp = 1.0
    _add_wrist(root, palm, config, home)
    return pads_added
