"""The tactile four-fingered hand: names and dimensions (``constants``), its MJCF builder
(``hand_mjcf``), the scripted grasp (``grasp``) and hand-object contact queries (``contacts``)."""

from vihope_env.hand.constants import (FINGER_NAMES, JOINT_NAMES, PAD_HALF_SIZES, PAD_NAMES, PAD_SITE_NAMES,
                                       PALM_BODY, WRIST_MOCAP_BODY)
from vihope_env.hand.hand_mjcf import HandConfig, add_hand, add_menagerie_hand, build_hand

__all__ = ["FINGER_NAMES", "JOINT_NAMES", "PAD_NAMES", "PAD_SITE_NAMES", "PAD_HALF_SIZES", "PALM_BODY",
           "WRIST_MOCAP_BODY", "HandConfig", "add_hand", "add_menagerie_hand", "build_hand"]
