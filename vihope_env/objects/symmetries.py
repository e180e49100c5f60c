"""Symmetry metadata of the default objects, in the object frame of ``procedural.py``.

Reasoning, object by object (``near_symmetric`` marks symmetries that hold for the geometry we
model but that the real object's appearance or fine geometry breaks, so an estimator is expected
to resolve them from image features and the flip filter gates, rather than folds, such flips):

- tomato_soup_can, tuna_fish_can: cylinders with identical rims at both ends, so the shape is
  unchanged by any turn about the can axis (z, continuous) and by a 180 deg flip about a
  perpendicular axis (x). Their label is the only cue and is treated as uninformative (ADD-S).
- potted_meat_can, gelatin_box, pudding_box: rectangular (rounded) boxes with three distinct
  edge lengths: the 180 deg turns about x, y and z map them onto themselves.
- foam_brick: a 50 x 75 x 50 mm block: its square cross-section (x = z) adds the 90 deg turns
  about y and the 180 deg turns about the two xz diagonals (the dihedral group of order 8).
- mustard_bottle: the elliptic body, shoulder and centred cap are unchanged by a 180 deg turn
  about the bottle axis (z) that swaps front and back; the real bottle's label and its offset,
  angled nozzle break it, and the paper notes visual features are needed to tell front from back:
  near_symmetric.
- adjustable_wrench, scissors: flat objects whose modelled outline is mirror-symmetric across
  their long axis, so flipping them over (180 deg about x) maps the shape onto itself; real ones
  differ (the wrench's worm gear and angled jaw, scissors' unequal loops and blade overlap; the
  paper shows a 180 deg scissors flip failure): near_symmetric.
- banana (tapered, curved, with a stem at one end) and mug (handle): no proper rotational symmetry.
"""

from __future__ import annotations

import numpy as np

from vihope.symmetry import Symmetry

__all__ = ["DEFAULT_SYMMETRIES", "default_symmetry", "rotate_symmetry"]

_S = float(np.sqrt(0.5))
_X180 = (0.0, 1.0, 0.0, 0.0)
_Y180 = (0.0, 0.0, 1.0, 0.0)
_Z180 = (0.0, 0.0, 0.0, 1.0)
_BOX = (_X180, _Y180, _Z180)
_SQUARE_Y = (_X180, _Y180, _Z180, (_S, 0.0, _S, 0.0), (_S, 0.0, -_S, 0.0), (0.0, _S, 0.0, _S), (0.0, _S, 0.0, -_S))

DEFAULT_SYMMETRIES: dict[str, Symmetry] = {
    "mustard_bottle": Symmetry(discrete=(_Z180,), near_symmetric=True),
    "gelatin_box": Symmetry(discrete=_BOX),
    "adjustable_wrench": Symmetry(discrete=(_X180,), near_symmetric=True),
    "scissors": Symmetry(discrete=(_X180,), near_symmetric=True),
    "tomato_soup_can": Symmetry(discrete=(_X180,), axis=(0.0, 0.0, 1.0)),
    "potted_meat_can": Symmetry(discrete=_BOX),
    "tuna_fish_can": Symmetry(discrete=(_X180,), axis=(0.0, 0.0, 1.0)),
    "pudding_box": Symmetry(discrete=_BOX),
    "banana": Symmetry(),
    "foam_brick": Symmetry(discrete=_SQUARE_Y),
    "mug": Symmetry(),
}


def default_symmetry(name: str) -> Symmetry:
    """Symmetry of a default object (short name); ``Symmetry()`` (none) for unknown names."""
    return DEFAULT_SYMMETRIES.get(name, Symmetry())


def rotate_symmetry(symmetry: Symmetry, rotation: np.ndarray) -> Symmetry:
    """Express a symmetry in another frame: ``rotation`` ``(3, 3)`` maps old-frame vectors to the new frame.

    A symmetry rotation ``S`` becomes ``R S R^T``; for a quaternion ``(w, v)`` that is ``(w, R v)``.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or abs(np.linalg.det(r) - 1.0) > 1e-6:
        raise ValueError(f"rotation must be a proper (3, 3) rotation matrix, got shape {r.shape}")
    discrete = tuple((float(q[0]), *(float(c) for c in r @ np.asarray(q[1:], float))) for q in symmetry.discrete)
    axis = None if symmetry.axis is None else tuple(float(c) for c in r @ np.asarray(symmetry.axis, float))
    return Symmetry(discrete=discrete, axis=axis, near_symmetric=symmetry.near_symmetric)
