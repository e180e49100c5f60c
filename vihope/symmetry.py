"""Object symmetry metadata, shared by ADD-S, the flip filter and the simulator's object set."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vihope.geometry import quat_canonical, quat_conjugate, quat_from_axis_angle, quat_multiply, quat_normalize

__all__ = ["Symmetry", "fold_to_reference", "discrete_set", "unit_axis", "flip_hypotheses"]


@dataclass(frozen=True)
class Symmetry:
    """Rotational symmetries of an object, in the object frame.

    Attributes:
        discrete: wxyz quaternions ``S`` such that the shape is unchanged by ``R @ S`` (the identity
            is implied and need not be listed). Example: a box has 180 deg turns about x, y, z.
        axis: unit axis ``(3,)`` of a continuous rotational symmetry (a can about its long axis), or None.
        near_symmetric: True when the shape is (nearly) symmetric but the appearance is not (a
            mustard bottle's front/back, scissors flipped): the symmetry above is then geometric only,
            and the flip filter gates flips instead of folding them.
    """

    discrete: tuple[tuple[float, float, float, float], ...] = ()
    axis: tuple[float, float, float] | None = None
    near_symmetric: bool = False

    def __post_init__(self) -> None:
        for q in self.discrete:
            if len(q) != 4:
                raise ValueError(f"symmetry quaternion must have 4 entries (w, x, y, z), got {q}")
        if self.axis is not None:
            a = np.asarray(self.axis, dtype=np.float64)
            if a.shape != (3,) or np.linalg.norm(a) < 1e-9:
                raise ValueError(f"symmetry axis must be a non-zero 3-vector, got {self.axis}")

    @property
    def is_symmetric(self) -> bool:
        """True when any symmetry (discrete or continuous) is declared."""
        return bool(self.discrete) or self.axis is not None

    def rotations(self, n_continuous: int = 36) -> np.ndarray:
        """All symmetry rotations as ``(S, 4)`` wxyz quaternions, identity first.

        A continuous axis is sampled at ``n_continuous`` angles; combined with the discrete set.
        """
        base = [np.array([1.0, 0.0, 0.0, 0.0])] + [quat_canonical(np.array(q)) for q in self.discrete]
        if self.axis is None:
            return np.stack(base)
        angles = np.linspace(0.0, 2 * np.pi, n_continuous, endpoint=False)
        cont = quat_from_axis_angle(np.tile(np.asarray(self.axis, float), (n_continuous, 1)), angles)
        out = [quat_multiply(c, b) for b in base for c in cont]
        return quat_canonical(np.stack(out))

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return {"discrete": [list(q) for q in self.discrete],
                "axis": None if self.axis is None else list(self.axis),
                "near_symmetric": self.near_symmetric}

    @staticmethod
    def from_dict(d: dict) -> "Symmetry":
        """Inverse of :meth:`to_dict`."""
        return Symmetry(discrete=tuple(tuple(float(x) for x in q) for q in d.get("discrete", ())),
                        axis=None if d.get("axis") is None else tuple(float(x) for x in d["axis"]),
                        near_symmetric=bool(d.get("near_symmetric", False)))


def unit_axis(symmetry: Symmetry | None) -> np.ndarray | None:
    """The unit ``(3,)`` axis of a continuous symmetry, or None."""
    if symmetry is None or symmetry.axis is None:
        return None
    a = np.asarray(symmetry.axis, dtype=np.float64)
    return a / np.linalg.norm(a)


def discrete_set(symmetry: Symmetry | None) -> np.ndarray:
    """``(1 + K, 4)`` unit wxyz quaternions: the identity, then the declared discrete symmetries."""
    base = [np.array([1.0, 0.0, 0.0, 0.0])]
    if symmetry is not None:
        base += [quat_normalize(np.asarray(q, dtype=np.float64)) for q in symmetry.discrete]
    return np.stack(base)


def fold_to_reference(q: np.ndarray, q_ref: np.ndarray, symmetry: Symmetry | None) -> np.ndarray:
    """The symmetry-equivalent of ``q`` nearest ``q_ref``, sign-aligned to ``q_ref`` (``(4,)`` wxyz).

    Candidates are ``q * R_axis(theta) * S`` for every discrete ``S`` (identity included) and, with a
    continuous axis, the angle ``theta`` that maximises ``|<q_ref, candidate>|`` (closed form).
    Without symmetry this is just the sign alignment.
    """
    q_ref = quat_normalize(q_ref)
    q = quat_normalize(q)
    if float(np.dot(q, q_ref)) < 0.0:  # align the sign first: q and -q then follow one path, bit for bit
        q = -q
    base = discrete_set(symmetry)
    axis = unit_axis(symmetry)
    d = quat_multiply(quat_conjugate(q_ref), q)  # the residual rotation, body frame of q_ref
    s_conj = quat_conjugate(base)
    if axis is None:
        scores = np.abs(quat_multiply(d[None], base)[:, 0])
        best = int(np.argmax(scores))
        cand = quat_multiply(q, base[best])
    else:
        # w of d * R_axis(theta) * S is A cos(theta/2) + B sin(theta/2), A = <d, S*>, B = <d*(0, a), S*>
        da = quat_multiply(d, np.concatenate([[0.0], axis]))
        a_coef = s_conj @ d
        b_coef = s_conj @ da
        best = int(np.argmax(np.hypot(a_coef, b_coef)))
        half = math.atan2(b_coef[best], a_coef[best])
        r_axis = np.concatenate([[math.cos(half)], math.sin(half) * axis])
        cand = quat_multiply(quat_multiply(q, r_axis), base[best])
    cand = quat_normalize(cand)
    return -cand if float(np.dot(cand, q_ref)) < 0.0 else cand


_HALF_TURNS = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def flip_hypotheses(symmetry: Symmetry | None, max_size: int = 48) -> np.ndarray:
    """``(K, 4)`` the orientations an estimator may confuse with the true one, identity first.

    The group generated by the half-turns about the object's x, y and z axes and, for a
    ``near_symmetric`` object, its declared discrete symmetries (closed under composition, so a
    switch of hypothesis maps the set onto itself; at most ``max_size`` members).
    """
    gens = list(_HALF_TURNS)
    if symmetry is not None and symmetry.near_symmetric:
        gens += list(discrete_set(symmetry)[1:])     # the declared ones, normalised (identity dropped)
    members = [np.array([1.0, 0.0, 0.0, 0.0])]
    frontier = list(members)
    while frontier and len(members) < max_size:
        new = []
        for a in frontier:
            for g in gens:
                c = quat_canonical(quat_multiply(a, g))
                if all(abs(float(np.dot(c, m))) < 1.0 - 1e-9 for m in members + new):
                    new.append(c)
        members += new[:max_size - len(members)]
        frontier = new
    return np.stack(members)
