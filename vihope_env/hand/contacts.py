"""Queries on MuJoCo's hand-object contacts: which fingers (and which pads) touch the object, and how
deep the object penetrates the hand. Pure functions of ``(model, data)`` and cached ids.
"""

from __future__ import annotations

import mujoco
import numpy as np

from vihope_env.hand import constants as C

__all__ = ["PALM_INDEX", "body_finger_index", "object_contacts", "finger_contact_counts",
           "pad_contact_counts", "deepest_penetration"]

PALM_INDEX = len(C.FINGER_NAMES)  # index used for the palm (and the hand root) in the per-body map


def body_finger_index(model: mujoco.MjModel, hand_body_ids: np.ndarray, palm_body_id: int) -> np.ndarray:
    """(nbody,) int: finger index 0..3 of each hand body, ``PALM_INDEX`` for the palm, -1 otherwise.

    A body belongs to a finger when its name (after any ``prefix/``) starts with the finger's name
    (built-in hand) or its Menagerie prefix (``ff_``, ``mf_``, ``rf_``, ``th_``).
    """
    prefixes = {**{f: i for i, f in enumerate(C.FINGER_NAMES)}, "ff_": 0, "mf_": 1, "rf_": 2, "th_": 3}
    out = np.full(model.nbody, -1, dtype=int)
    for b in hand_body_ids:
        name = model.body(int(b)).name.rsplit("/", 1)[-1]
        out[b] = next((i for p, i in prefixes.items() if name.startswith(p)), PALM_INDEX)
    out[palm_body_id] = PALM_INDEX
    return out


def object_contacts(model: mujoco.MjModel, data: mujoco.MjData, object_body_id: int) -> tuple[np.ndarray, ...]:
    """Contacts that involve the object: (contact indices (k,), other body ids (k,), dist (k,) m)."""
    n = data.ncon
    if n == 0:
        empty = np.zeros(0, dtype=int)
        return empty, empty, np.zeros(0)
    g1, g2 = data.contact.geom1[:n], data.contact.geom2[:n]
    b1, b2 = model.geom_bodyid[g1], model.geom_bodyid[g2]
    sel = (b1 == object_body_id) ^ (b2 == object_body_id)
    other = np.where(b1 == object_body_id, b2, b1)[sel]
    return np.flatnonzero(sel), other, data.contact.dist[:n][sel]


def finger_contact_counts(model: mujoco.MjModel, data: mujoco.MjData, object_body_id: int,
                          body_finger: np.ndarray) -> np.ndarray:
    """(5,) number of object contacts per finger (``FINGER_NAMES`` order) and the palm (last)."""
    _, other, _ = object_contacts(model, data, object_body_id)
    idx = body_finger[other]
    return np.bincount(idx[idx >= 0], minlength=PALM_INDEX + 1)


def pad_contact_counts(model: mujoco.MjModel, data: mujoco.MjData, object_body_id: int,
                       pad_site_ids: np.ndarray, tolerance: float = 0.003) -> np.ndarray:
    """(12,) number of object contacts lying on each pad's sensing face (``PAD_NAMES`` order).

    A contact point counts for a pad when, in the pad site's frame, it is within the face's half
    extents (+ ``tolerance``) and within ``tolerance`` (m) of the face plane.
    """
    counts = np.zeros(len(pad_site_ids), dtype=int)
    idx, other, _ = object_contacts(model, data, object_body_id)
    if len(idx) == 0 or len(pad_site_ids) == 0:
        return counts
    pos = data.contact.pos[idx]  # (k, 3)
    site_body = model.site_bodyid[pad_site_ids]
    for p, site in enumerate(pad_site_ids):
        on_body = other == site_body[p]
        if not on_body.any():
            continue
        local = (pos[on_body] - data.site_xpos[site]) @ data.site_xmat[site].reshape(3, 3)
        hx, hy = C.PAD_HALF_SIZES[p]
        inside = ((np.abs(local[:, 0]) <= hx + tolerance) & (np.abs(local[:, 1]) <= hy + tolerance)
                  & (np.abs(local[:, 2]) <= tolerance))
        counts[p] = int(inside.sum())
    return counts


def deepest_penetration(model: mujoco.MjModel, data: mujoco.MjData, object_body_id: int,
                        body_finger: np.ndarray) -> float:
    """Most negative signed distance (m) of the object's contacts with the hand (0 if none)."""
    _, other, dist = object_contacts(model, data, object_body_id)
    hand = body_finger[other] >= 0
    return float(min(0.0, dist[hand].min())) if hand.any() else 0.0
