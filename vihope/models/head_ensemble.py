"""An ensemble of pose heads on one network (not in the paper): ``ModelConfig.head_members`` > 1.

The refit stage trains fresh pose heads on a frozen network; their initialisation alone moves the
validation Angular-S by about 3 deg (session 13: refit seeds 0/1/2). Averaging the heads of several
refit runs of one snapshot gives a model that does not depend on which seed was drawn, and is
usually better than the mean member. :func:`vihope.ensemble.merge_head_members` builds such a
checkpoint from refit runs; the members are trained separately, never as an ensemble (the trainer
refuses ``head_members > 1``).

The ensemble's position is the mean of the members' positions. Its rotation is a vote, then an
average (:func:`robust_mean_rotation`): the medoid member (least summed angle to the others) and
the average (:func:`~vihope.models.rotation.mean_quat_torch`, sign-invariant) of the members within
``inlier_deg`` of it. A plain average is wrong here: on a near-symmetric object one member can sit on
the flipped face, and the mean of a rotation and its 180-deg flip is 90 deg from both (release 13's
three refit heads: validation Angular-S 63.9 deg averaged, 50.2 deg voted with ``inlier_deg`` 90,
against 51.6-54.8 deg for the members; README). Only one rotation hypothesis per member is supported.
Members that score a rotation grid ("bins") are not voted: their grid probabilities are averaged
and the average decoded (:func:`~vihope.models.rotation_bins.probabilities_to_quat`), which keeps
one mode where the members split between two.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from vihope.models.config import ModelConfig
from vihope.models.pose_heads import PoseHeads, rotation_output_to_quat
from vihope.models.rotation import QUAT_CANDIDATE_TABLE
from vihope.models.rotation_bins import probabilities_to_quat

_QUAT_TABLE_NP, _QUAT_CONST_NP = (t.numpy() for t in QUAT_CANDIDATE_TABLE)

__all__ = ["PoseHeadEnsemble", "build_pose_heads", "robust_mean_rotation"]


def robust_mean_rotation(quats: torch.Tensor, inlier_deg: float) -> torch.Tensor:
    """``(B, 4)`` rotation of ``(B, K, 4)`` members' quaternions: the average of the members within
    ``inlier_deg`` of the medoid (the member with the least summed angle to the others; ties: the
    first). ``inlier_deg`` 0 keeps the medoid alone, 180 averages all. A vote, computed in NumPy
    float64 (tiny arrays, where NumPy's per-call cost is a fraction of torch's): not differentiable."""
    if quats.ndim != 3 or quats.shape[-1] != 4:
        raise ValueError(f"robust_mean_rotation expects (B, K, 4) quaternions, got {tuple(quats.shape)}")
    return _voted_like(_float64_numpy(quats), inlier_deg, quats)


def _float64_numpy(t: torch.Tensor) -> np.ndarray:
    """``t`` as a float64 NumPy array on the CPU (no gradient), for the vote."""
    return t.detach().to("cpu", torch.float64).numpy()


def _voted_like(quats: np.ndarray, inlier_deg: float, like: torch.Tensor) -> torch.Tensor:
    """:func:`_vote` of ``(B, K, 4)`` float64 quaternions, back as a tensor on ``like``'s device and dtype."""
    return torch.from_numpy(_vote(quats, inlier_deg)).to(device=like.device, dtype=like.dtype)


def _vote(q: np.ndarray, inlier_deg: float) -> np.ndarray:
    """:func:`robust_mean_rotation` of ``(B, K, 4)`` float64 quaternions, ``(B, 4)`` with ``w >= 0``:
    medoid by summed angle, inliers within ``inlier_deg`` of it, then the mean of
    :func:`~vihope.models.rotation.mean_quat_torch` (the top eigenvector of ``sum_k w_k q_k q_k^T``)."""
    q = q / np.sqrt((q * q).sum(axis=-1, keepdims=True)).clip(min=1e-8)
    cos_half = np.minimum(np.abs(q @ q.transpose(0, 2, 1)), 1.0)              # (B, K, K) cos(angle / 2)
    medoid = np.arccos(cos_half).sum(axis=-1).argmin(axis=-1)                  # (B,)
    rows = np.arange(q.shape[0])
    to_medoid = 2.0 * np.arccos(cos_half[rows, medoid])                        # (B, K) rad
    weight = (to_medoid <= math.radians(float(inlier_deg)) + 1e-9).astype(np.float64)
    weight[rows, medoid] = 1.0                                                 # the medoid itself counts
    vector = np.linalg.eigh((q * weight[..., None]).transpose(0, 2, 1) @ q)[1][..., -1]   # eigenvalues ascending
    return np.where(vector[:, :1] < 0.0, -vector, vector)


def _quats_from_6d(r: np.ndarray) -> np.ndarray:
    """NumPy float64 twin of ``rotation_output_to_quat(r, "6d")`` for inference: ``(N, 6)`` -> ``(N, 4)``
    unit wxyz (Gram-Schmidt as :func:`~vihope.models.rotation.rotation_6d_to_matrix`, then the
    candidate rows of :func:`~vihope.models.rotation.matrix_to_quat_torch`, from the same table)."""
    a1, a2 = r[:, :3], r[:, 3:]
    b1 = a1 / np.sqrt((a1 * a1).sum(axis=1, keepdims=True)).clip(min=1e-8)
    a2 = a2 - (b1 * a2).sum(axis=1, keepdims=True) * b1
    b2 = a2 / np.sqrt((a2 * a2).sum(axis=1, keepdims=True)).clip(min=1e-8)
    b3 = b1[:, [1, 2, 0]] * b2[:, [2, 0, 1]] - b1[:, [2, 0, 1]] * b2[:, [1, 2, 0]]   # b1 x b2
    flat = np.stack([b1, b2, b3], axis=-1).reshape(-1, 9)                     # columns b1, b2, b3; row-major
    cands = (flat @ _QUAT_TABLE_NP + _QUAT_CONST_NP).reshape(-1, 4, 4)
    q = cands[np.arange(cands.shape[0]), cands.diagonal(axis1=1, axis2=2).argmax(axis=1)]
    return q / np.sqrt((q * q).sum(axis=1, keepdims=True))


class PoseHeadEnsemble(nn.Module):
    """``K`` :class:`PoseHeads` on one input; the same call signatures as one :class:`PoseHeads`.

    ``(features (B, D), mu (B, 3), sigma (B,)) -> (position (B, 3) m, quaternion (B, 4) unit)``: the
    members' mean position and :func:`robust_mean_rotation`. Weights live in ``members.<k>.*``.
    """

    def __init__(self, members: int, in_dim: int, hidden: tuple[int, ...], rotation_representation: str = "6d",
                 inlier_deg: float = 90.0, bins: int = 4096) -> None:
        super().__init__()
        if isinstance(members, bool) or not isinstance(members, int) or members < 2:
            raise ValueError(f"PoseHeadEnsemble needs an integer >= 2 members, got {members!r}")
        if not 0.0 <= float(inlier_deg) <= 180.0:
            raise ValueError(f"inlier_deg must be in [0, 180], got {inlier_deg!r}")
        if not hidden:
            raise ValueError("PoseHeadEnsemble needs at least one hidden layer (head_hidden), got none")
        self.inlier_deg = float(inlier_deg)
        self.members = nn.ModuleList(PoseHeads(in_dim, hidden, rotation_representation, bins=bins)
                                     for _ in range(members))
        self.in_dim = in_dim
        self.hypotheses = 1
        self.representation = rotation_representation
        self.bins = bins

    def member_outputs(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's ``(positions (B, K, 3) m, quaternions (B, K, 4))``: what each member's own
        forward pass gives, computed for all members at once (:meth:`_fused`)."""
        positions, rotations = self._member_raw(features, mu, sigma)
        return positions.transpose(0, 1), rotation_output_to_quat(rotations, self.representation,
                                                                  self.bins).transpose(0, 1)

    def _member_raw(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(positions (K, B, 3) m, raw rotation outputs (K, B, w))`` of every member."""
        if features.ndim != 2 or features.shape[1] != self.in_dim:
            raise ValueError(f"PoseHeadEnsemble expects (B, {self.in_dim}) features, got {tuple(features.shape)}")
        first_weight, first_bias, middle, last_translation, last_rotation = self._fused()
        k, b = len(self.members), features.shape[0]
        if b == 1:      # one product of the (1, D) row with all first layers (see _fused)
            hidden = torch.addmm(first_bias, features, first_weight).reshape(2 * k, 1, -1)       # (2K, 1, H)
        else:           # the same weights as 2K (D, H) matrices, a view: faster than one wide product here
            per_mlp = first_weight.view(first_weight.shape[0], 2 * k, -1).transpose(0, 1)      # (2K, D, H)
            hidden = torch.baddbmm(first_bias.view(2 * k, 1, -1), features.expand(2 * k, b, -1), per_mlp)
        z = _stacked_mlp(middle, torch.relu(hidden))                               # (2K, B, H')
        residual = _stacked_mlp(last_translation, z[:k])                           # (K, B, 3)
        return mu[None] + sigma[None, :, None] * residual, _stacked_mlp(last_rotation, z[k:])

    def _fused(self) -> tuple:
        """The 2K MLPs (K translation, then K rotation) in the form :meth:`member_outputs` runs them.

        All first layers read the same features, so they are one ``(D, 2K * H)`` matrix with each
        member's input standardisation folded in (``W (x - m) / s = (W / s) x - (W / s) m``, folded in
        float64). At batch 1, where reading the weights (about 19 MB for four members) bounds the
        time, one product of the row with that matrix is faster than the members' batched products;
        at batch 32 the batched products of its ``(2K, D, H)`` view are. Then the later hidden
        layers stacked 2K deep and the two output layers K deep (:func:`_stack_mlps`):
        ``(first_weight, first_bias, middle, last_translation, last_rotation)``.

        Kept until a weight or an input statistic changes: written in place (its version counter
        moves on, as with ``load_state_dict``) or moved to another device or dtype (its storage
        changes). Rebuilt on every call while gradients flow. Kept for good once :meth:`freeze` ran.
        """
        def fuse() -> tuple:
            mlps = [m.translation for m in self.members] + [m.rotation for m in self.members]
            stats = [(m.input_mean, m.input_std) for m in self.members] * 2
            weights, biases = [], []
            for net, (mean, std) in zip(mlps, stats):
                w = net[0].weight / std                                          # (H, D)
                biases.append(net[0].bias - (w.double() @ mean.double()).to(w.dtype))
                weights.append(w)
            k = len(self.members)
            return (torch.cat(weights).t().contiguous(), torch.cat(biases), _stack_mlps([n[2:-1] for n in mlps]),
                    _stack_mlps([n[-1:] for n in mlps[:k]]), _stack_mlps([n[-1:] for n in mlps[k:]]))

        frozen = getattr(self, "_frozen", None)
        if frozen is not None:
            return frozen
        tensors = [t for m in self.members for t in _member_tensors(m)]
        if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
            return fuse()
        key = tuple((t.data_ptr(), t._version) for t in tensors)
        if getattr(self, "_fused_key", None) != key:
            with torch.no_grad():
                self._fused_cache = fuse()
            self._fused_key = key
        return self._fused_cache

    @torch.no_grad()
    def freeze(self) -> None:
        """For an inference-only copy: build the :meth:`_fused` weights now and keep them for good.

        A frozen ensemble no longer reads its members' tensors on each call to see whether one changed
        (about 70 tensors for four members, on every batch-1 estimate); later changes to its weights,
        statistics, device or dtype are not seen. :class:`vihope.estimator.ViHOPE` freezes
        the private copy it runs (:func:`vihope.models.fusion.inference_copy`).
        """
        self._frozen = None
        self._frozen = self._fused()

    def outputs(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, None]:
        """``(position (B, 3), quaternions (B, 1, 4), None)``, as :meth:`PoseHeads.outputs` with one hypothesis."""
        if self.representation == "bins":     # the members' grid probabilities averaged, then decoded
            position, probs = self.rotation_probabilities(features, mu, sigma)
            return position, probabilities_to_quat(probs, self.bins).to(position.dtype)[:, None], None
        positions, rotations = self._member_raw(features, mu, sigma)
        k, b, width = rotations.shape
        raw = _float64_numpy(rotations).transpose(1, 0, 2)                                   # (B, K, w)
        # the vote on B x K rows, in NumPy as robust_mean_rotation; 6-D outputs converted there too
        quats = _quats_from_6d(raw.reshape(-1, 6)).reshape(b, k, 4) if width == 6 else raw
        return positions.mean(dim=0), _voted_like(quats, self.inlier_deg, rotations)[:, None], None

    def rotation_probabilities(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Grid members only: ``(position (B, 3) m, the members' mean grid probabilities (B, N) float64)``."""
        if self.representation != "bins":
            raise ValueError(f"rotation_probabilities needs grid ('bins') members, got {self.representation!r}")
        positions, rotations = self._member_raw(features, mu, sigma)
        return positions.mean(dim=0), torch.softmax(rotations.double(), dim=-1).mean(dim=0)

    def forward(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, all_hypotheses: bool = False,
                probabilities: bool = False) -> tuple[torch.Tensor, torch.Tensor] | dict[str, torch.Tensor]:
        if probabilities:                  # grid members: (position, mean grid probabilities)
            return self.rotation_probabilities(features, mu, sigma)
        position, quats, _ = self.outputs(features, mu, sigma)
        out = {"position": position, "quaternion": quats[:, 0]}
        return out if all_hypotheses else (position, quats[:, 0])

    def reset_parameters(self, seed: int) -> None:
        raise ValueError("a pose-head ensemble is not trained as one: refit single-head models from one snapshot "
                         "with different --seed values and merge them with vihope-ensemble")


def _member_tensors(member: PoseHeads) -> list[torch.Tensor]:
    """A member's input statistics and MLP weights, read as attributes (``parameters()`` walks the
    module tree, a cost paid on every batch-1 estimate)."""
    layers = [layer for net in (member.translation, member.rotation) for layer in net if isinstance(layer, nn.Linear)]
    return [member.input_mean, member.input_std, *(t for layer in layers for t in (layer.weight, layer.bias))]


def _stack_mlps(mlps: list[nn.Sequential]) -> list[tuple[torch.Tensor, torch.Tensor] | None]:
    """Per layer of K same-shaped ``Linear``/``ReLU`` MLPs: ``(weight^T (K, in, out), bias (K, 1, out))``
    for a ``Linear``, None for a ``ReLU``."""
    stacked: list[tuple[torch.Tensor, torch.Tensor] | None] = []
    for layers in zip(*mlps):
        if isinstance(layers[0], nn.Linear):
            stacked.append((torch.stack([layer.weight.t() for layer in layers]),
                            torch.stack([layer.bias for layer in layers])[:, None]))
        elif isinstance(layers[0], nn.ReLU):
            stacked.append(None)
        else:
            raise TypeError(f"pose-head MLPs hold Linear and ReLU layers, got {type(layers[0]).__name__}")
    return stacked


def _stacked_mlp(stacked: list[tuple[torch.Tensor, torch.Tensor] | None], z: torch.Tensor) -> torch.Tensor:
    """``(K, B, out)``: the K MLPs of :func:`_stack_mlps`, the k-th applied to ``z[k]`` ``(K, B, in)``."""
    for layer in stacked:
        z = torch.relu(z) if layer is None else torch.baddbmm(layer[1], z, layer[0])
    return z


def build_pose_heads(in_dim: int, config: ModelConfig) -> PoseHeads | PoseHeadEnsemble:
    """The pose heads ``config`` asks for: one :class:`PoseHeads`, or an ensemble of ``config.head_members``."""
    if config.head_members == 1:
        return PoseHeads(in_dim, config.head_hidden, config.rotation_representation, config.rotation_hypotheses,
                         config.rotation_bins)
    return PoseHeadEnsemble(config.head_members, in_dim, config.head_hidden, config.rotation_representation,
                            config.head_inlier_deg, config.rotation_bins)
