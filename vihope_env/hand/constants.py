"""Names and fixed dimensions of the ViHOPE hand (Allegro-like, four fingers, 12 tactile pads).

Hand (palm) frame: origin at the finger-base plane of the palm, +z along the straight fingers,
+x the palm normal on the palmar (grasping) side, +y toward the index finger (a right hand).
All lengths in metres, angles in radians.

Order conventions (fixed; the env, the tactile model and the datasets rely on them):
- ``JOINT_NAMES`` is the actuator order: index, middle, ring, thumb, four joints each
  (Allegro joints 0-15).
- ``PAD_NAMES``: per finger, the proximal, medial and distal pad (for the thumb the last three
  links: the short rotation link, the medial and the distal link).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FINGER_NAMES",
    "LINK_NAMES",
    "THUMB_LINK_NAMES",
    "JOINT_NAMES",
    "ACTUATOR_NAMES",
    "BODY_NAMES",
    "PAD_LINKS",
    "PAD_NAMES",
    "PAD_GEOM_NAMES",
    "PAD_SITE_NAMES",
    "PAD_HALF_SIZES",
    "PAD_HALF_THICKNESS",
    "PAD_CENTER_Z",
    "PALM_BODY",
    "HAND_ROOT_JOINT",
    "WRIST_MOCAP_BODY",
    "WRIST_WELD",
    "GRASP_SITE",
    "GRASP_CENTER_IN_PALM",
    "PALM_FACE_X",
    "FINGER_BASE_Y",
    "PROXIMAL_LENGTH",
    "MEDIAL_LENGTH",
    "DISTAL_LENGTH",
    "THUMB_LENGTHS",
    "JOINT_RANGES",
    "LINK_HALF_THICKNESS",
    "LINK_HALF_WIDTH",
    "FINGERTIP_RADIUS",
    "ABDUCTION_LINK_LENGTH",
    "PALM_HALF_SIZE",
    "PALM_CENTER",
]

FINGER_NAMES: tuple[str, ...] = ("index", "middle", "ring", "thumb")
LINK_NAMES: tuple[str, ...] = ("base", "proximal", "medial", "distal")
THUMB_LINK_NAMES: tuple[str, ...] = ("base", "proximal", "medial", "distal")

# Joint k of a finger moves link LINK_NAMES[k]: j0 abduction (thumb: opposition), j1-j3 flexion
# (thumb: j1 rotation about the thumb's own axis, j2-j3 flexion).
JOINT_NAMES: tuple[str, ...] = tuple(f"{f}_j{k}" for f in FINGER_NAMES for k in range(4))
ACTUATOR_NAMES: tuple[str, ...] = tuple(f"{j}_act" for j in JOINT_NAMES)
BODY_NAMES: tuple[str, ...] = tuple(f"{f}_{link}" for f in FINGER_NAMES for link in LINK_NAMES)

PAD_LINKS: tuple[str, ...] = ("proximal", "medial", "distal")
PAD_NAMES: tuple[str, ...] = tuple(f"{f}_{link}_pad" for f in FINGER_NAMES for link in PAD_LINKS)
PAD_GEOM_NAMES: tuple[str, ...] = PAD_NAMES
PAD_SITE_NAMES: tuple[str, ...] = tuple(f"{p}_site" for p in PAD_NAMES)

PALM_BODY = "palm"
HAND_ROOT_JOINT = "hand_root"
WRIST_MOCAP_BODY = "wrist_mocap"
WRIST_WELD = "wrist_weld"
GRASP_SITE = "grasp_center"

# Published Allegro dimensions (m).
PROXIMAL_LENGTH = 0.054
MEDIAL_LENGTH = 0.0384
DISTAL_LENGTH = 0.0267
FINGERTIP_RADIUS = 0.012
ABDUCTION_LINK_LENGTH = 0.0164
THUMB_LENGTHS = (0.0177, 0.0514, 0.0423)  # rotation link, medial, distal (incl. tip)
FINGER_BASE_Y = (0.0435, 0.0, -0.0435)  # index, middle, ring
PALM_HALF_SIZE = (0.0204, 0.0565, 0.0475)
PALM_CENTER = (-0.0093, 0.0, -0.0475)
PALM_FACE_X = PALM_CENTER[0] + PALM_HALF_SIZE[0]  # palmar face of the palm box
LINK_HALF_THICKNESS = 0.0098  # along the link's palm-normal (x) axis
LINK_HALF_WIDTH = 0.01375  # across the link (y)

# Allegro joint ranges (rad), rows in JOINT_NAMES order.
_FINGER_RANGES = ((-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618))
_THUMB_RANGES = ((0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719))
JOINT_RANGES: np.ndarray = np.array(_FINGER_RANGES * 3 + _THUMB_RANGES, dtype=np.float64)
JOINT_RANGES.setflags(write=False)

# Tactile pads: thin boxes on the palmar face of each link; the sensing face is the outer face.
PAD_HALF_THICKNESS = 0.0015
_PAD_HALF_LENGTH = {"proximal": 0.022, "medial": 0.0155, "distal": 0.0165}
_THUMB_PAD_HALF_LENGTH = {"proximal": 0.0075, "medial": 0.022, "distal": 0.0175}
_PAD_HALF_WIDTH = 0.0115

# (12, 2): half extents of each pad's sensing face in its site frame: x along the link (toward
# the link's base), y across the link. The site's +z is the outward normal.
PAD_HALF_SIZES: np.ndarray = np.array(
    [
        (
            (_THUMB_PAD_HALF_LENGTH if f == "thumb" else _PAD_HALF_LENGTH)[link],
            _PAD_HALF_WIDTH,
        )
        for f in FINGER_NAMES
        for link in PAD_LINKS
    ],
    dtype=np.float64,
)
PAD_HALF_SIZES.setflags(write=False)

# (12,) position of each pad's centre along its link's axis (m from the link's joint).
_PAD_CENTER = {"proximal": PROXIMAL_LENGTH / 2, "medial": MEDIAL_LENGTH / 2, "distal": 0.0185}
_THUMB_PAD_CENTER = {"proximal": THUMB_LENGTHS[0] / 2, "medial": THUMB_LENGTHS[1] / 2, "distal": 0.0185}
PAD_CENTER_Z: np.ndarray = np.array(
    [(_THUMB_PAD_CENTER if f == "thumb" else _PAD_CENTER)[link] for f in FINGER_NAMES for link in PAD_LINKS])
PAD_CENTER_Z.setflags(write=False)

# Nominal centre of a grasped object in the palm frame (in front of the palm, under the fingers).
GRASP_CENTER_IN_PALM: np.ndarray = np.array([0.045, 0.0, -0.025])
GRASP_CENTER_IN_PALM.setflags(write=False)
