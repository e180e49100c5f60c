"""Pose MLPs ``T^t`` [512, 256, 32, 3] and ``T^r`` [512, 256, 32, 4] (paper Sec. III-B).

Input: ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)`` (``f_i`` left out for No-Vis-MLP). ``T^t`` gives the
translation residual ``t - mu^p`` in units of ``sigma^p`` (so ``t̂ = mu^p + sigma^p * T^t(.)``,
which keeps the regression scale-free); ``T^r`` gives the rotation, returned as a unit quaternion.

Rotation representation (``ModelConfig.rotation_representation``): the paper regresses a
quaternion directly ("quaternion", output 4). The default here is the continuous 6-D representation
of Zhou et al. (CVPR 2019; output 6, Gram-Schmidt to a matrix, then a quaternion): on this
project's CPU training budget a direct quaternion head did not learn rotation at all within 6
epochs (validation angular error stayed at ~125 deg, chance level), the known effect of the
discontinuity of 4-D rotation parameterisations. The heads' outputs and losses are unchanged.
A third representation, "bins" (not in the paper; the shipped heads since release 19), scores the
rotations of a grid of SO(3) and is trained by cross-entropy: :mod:`vihope.models.rotation_bins`. Its
forward pass's dict also carries the scores, ``rotation_logits``, for the loss.

Input standardisation: the learned parts of the heads' input (latents, image features) are of order
1, but ``mu^p`` (metres, a spread of ~2 cm about ~0.4 m) and ``sigma^p`` (a few cm) are not.
``input_mean`` / ``input_std`` (buffers, saved with the weights) z-score chosen columns before the
MLPs; the trainer sets them for the ``mu^p, sigma^p`` columns at the start of the first pose stage
(:meth:`PoseHeads.set_input_statistics`). In ViHOPE's ``refit`` stage (fresh heads on the trained,
frozen network) the learned features are z-scored too (``TrainConfig.standardize_frozen_features``;
the image features have means of about 1.4), never dividing a column by less than
``MIN_FEATURE_STD`` (0.1), so a near-constant column is not amplified. In the ``pose`` stage and
the baselines' ``direct`` stage the learned features can be an untrained network's output
(No-Shape-Completion's image encoder, about 0.003 wide before the end-to-end stage trains it; the
baselines' encoders), and rescaling them would amplify every later change, so only the metric
columns are z-scored there. The buffers default to the identity,
which is also what checkpoints written before they existed load with.

Rotation hypotheses (``ModelConfig.rotation_hypotheses``, not in the paper; 1 = the paper's single
output): ``T^r`` outputs ``M`` rotations and ``M`` scores. A near-symmetric object (the mustard
bottle turned 180 deg about its axis, the scissors flipped over) has two poses that fit its shape;
one regression trained on both regresses their mean, which is neither. With ``M`` hypotheses each
can settle on one mode, trained winner-takes-all (:func:`vihope.train.stages.pose_loss`), and
the scores, trained to name the winner, pick one from what the image shows (the label side). The
forward pass returns the best-scored hypothesis; :meth:`PoseHeads.outputs` gives all of them.
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.models.config import MAX_HYPOTHESES
from vihope.models.rotation import matrix_to_quat_torch, normalize_quat_torch, rotation_6d_to_matrix
from vihope.models.rotation_bins import bins_to_quat, rotation_grid

__all__ = ["mlp", "PoseHeads", "ROTATION_REPRESENTATIONS", "MIN_FEATURE_STD", "head_outputs", "rotation_output_to_quat"]

ROTATION_REPRESENTATIONS = ("6d", "quaternion", "bins")

#: The identity rotation in each representation (the heads' initial output; its length is the output width).
_IDENTITY = {"6d": (1.0, 0.0, 0.0, 0.0, 1.0, 0.0), "quaternion": (1.0, 0.0, 0.0, 0.0)}

#: Floor of a learned feature column's std when the heads' inputs are z-scored (see the module docstring).
MIN_FEATURE_STD = 0.1


def rotation_output_to_quat(r: torch.Tensor, representation: str, bins: int = 4096) -> torch.Tensor:
    """``(..., w)`` raw rotation output of ``T^r`` (w = 4 for "quaternion", 6 for "6d", the grid's size
    for "bins" of a ``bins`` grid: :func:`vihope.models.rotation_bins.bins_to_quat`, not differentiable)
    -> ``(..., 4)`` unit quaternion (wxyz)."""
    if representation == "quaternion":
        return normalize_quat_torch(r)
    if representation == "bins":
        return bins_to_quat(r, bins)
    return matrix_to_quat_torch(rotation_6d_to_matrix(r.reshape(-1, r.shape[-1]))).reshape(*r.shape[:-1], 4)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """``Linear -> ReLU`` per hidden width, then a linear output layer."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ReLU(inplace=True)]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


#: Initial outputs of hypotheses 2.. (turned 180 deg about x: the rotation's second and third columns flip).
_FLIPPED = {"6d": (1.0, 0.0, 0.0, 0.0, -1.0, 0.0), "quaternion": (0.0, 1.0, 0.0, 0.0)}


class PoseHeads(nn.Module):
    """``(features (B, D), mu (B, 3), sigma (B,)) -> (position (B, 3) m, quaternion (B, 4) unit)``.

    Args:
        in_dim: feature width D. hidden: hidden widths of both MLPs.
        rotation_representation: "6d", "quaternion" or "bins" (scores over a rotation grid,
            :mod:`vihope.models.rotation_bins`; the forward pass's dict then has ``rotation_logits``).
        hypotheses: rotation hypotheses ``M`` (1 = one rotation, no scores; see the module docstring).
        bins: the rotation grid's size for "bins".
    """

    def __init__(self, in_dim: int, hidden: tuple[int, ...], rotation_representation: str = "6d",
                 hypotheses: int = 1, bins: int = 4096) -> None:
        super().__init__()
        if rotation_representation not in ROTATION_REPRESENTATIONS:
            raise ValueError(f"rotation_representation must be one of {ROTATION_REPRESENTATIONS}, "
                             f"got {rotation_representation!r}")
        if isinstance(hypotheses, bool) or not isinstance(hypotheses, int) or not 1 <= hypotheses <= MAX_HYPOTHESES:
            raise ValueError(f"hypotheses must be an integer in [1, {MAX_HYPOTHESES}], got {hypotheses!r}")
        self.in_dim = in_dim
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        if rotation_representation == "bins" and hypotheses != 1:
            raise ValueError(f"rotation 'bins' scores every rotation of its grid: hypotheses must be 1, got {hypotheses}")
        self.representation = rotation_representation
        self.hypotheses = hypotheses
        self.bins = bins
        self._width = len(rotation_grid(bins)) if rotation_representation == "bins" \
            else len(_IDENTITY[rotation_representation])
        self.translation = mlp(in_dim, hidden, 3)
        self.rotation = mlp(in_dim, hidden, hypotheses * self._width + (hypotheses if hypotheses > 1 else 0))
        self._init_outputs()

    @torch.no_grad()
    def _init_outputs(self) -> None:
        """Start at the identity rotation (later hypotheses: turned 180 deg about x, so they differ from
        the first), equal scores (a grid's: all rotations alike), and a zero translation residual."""
        self.rotation[-1].bias.zero_()
        if self.representation != "bins":
            bias = [_IDENTITY[self.representation]] + [_FLIPPED[self.representation]] * (self.hypotheses - 1)
            init = torch.tensor([v for b in bias for v in b])
            self.rotation[-1].bias[:init.numel()].copy_(init)
        self.translation[-1].weight.mul_(0.1)
        self.translation[-1].bias.zero_()

    @torch.no_grad()
    def reset_parameters(self, seed: int) -> None:
        """Re-draw every weight from ``seed`` as at construction and reset the input statistics to the
        identity (the ``refit`` stage's fresh heads); the global torch RNG state is restored."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            for layer in (*self.translation, *self.rotation):
                if isinstance(layer, nn.Linear):
                    layer.reset_parameters()
        self._init_outputs()
        self.input_mean.zero_()
        self.input_std.fill_(1.0)

    def set_input_statistics(self, features: torch.Tensor, columns: tuple[int, int] | None = None,
                             min_std: torch.Tensor | None = None) -> None:
        """Set ``input_mean`` / ``input_std`` from ``(N >= 2, D)`` features, for the columns
        ``[start, stop)`` only (None = all); the other columns keep mean 0, std 1, and so does a
        constant column. ``min_std`` ``(D,)``: a per-column floor of the std (a column is never
        divided by less), None = no floor."""
        if features.ndim != 2 or features.shape[1] != self.in_dim or features.shape[0] < 2:
            raise ValueError(f"set_input_statistics expects (N >= 2, {self.in_dim}) features, "
                             f"got {tuple(features.shape)}")
        lo, hi = (0, self.in_dim) if columns is None else (int(columns[0]), int(columns[1]))
        if not 0 <= lo < hi <= self.in_dim:
            raise ValueError(f"columns must be a range [start, stop) within [0, {self.in_dim}], got {columns}")
        if min_std is not None and tuple(min_std.shape) != (self.in_dim,):
            raise ValueError(f"min_std must be ({self.in_dim},), got {tuple(min_std.shape)}")
        features = features.detach().double()[:, lo:hi]
        mean, std = features.mean(dim=0), features.std(dim=0)
        std = torch.where(std < 1e-6, torch.ones_like(std), std.clamp_min(1e-4))
        if min_std is not None:
            std = torch.maximum(std, min_std.detach().double()[lo:hi])
        self.input_mean.zero_()
        self.input_std.fill_(1.0)
        self.input_mean[lo:hi] = mean.to(self.input_mean.dtype)
        self.input_std[lo:hi] = std.to(self.input_std.dtype)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        # Checkpoints from before input standardisation: identity statistics, identical outputs.
        for name, fill in (("input_mean", torch.zeros), ("input_std", torch.ones)):
            if prefix + name not in state_dict:
                state_dict[prefix + name] = fill(self.in_dim)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def _raw(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(position (B, 3) m, raw rotation output (B, width))``."""
        if features.ndim != 2 or features.shape[1] != self.in_dim:
            raise ValueError(f"PoseHeads expects (B, {self.in_dim}) features, got {tuple(features.shape)}")
        features = (features - self.input_mean) / self.input_std
        return mu + sigma[:, None] * self.translation(features), self.rotation(features)

    def _rotations(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(quaternions (B, M, 4), scores (B, M) or None)`` of the raw rotation output."""
        m, w = self.hypotheses, self._width
        r = out[:, :m * w].reshape(-1, m, w)
        return rotation_output_to_quat(r, self.representation, self.bins), (out[:, m * w:] if m > 1 else None)

    def outputs(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(position (B, 3) m, quaternions (B, M, 4) unit, scores (B, M) logits or None when M = 1)``."""
        position, out = self._raw(features, mu, sigma)
        return (position, *self._rotations(out))

    def rotation_probabilities(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Grid heads only: ``(position (B, 3) m, grid probabilities (B, N) float64)``."""
        if self.representation != "bins":
            raise ValueError(f"rotation_probabilities needs grid ('bins') heads, got {self.representation!r}")
        position, raw = self._raw(features, mu, sigma)
        return position, torch.softmax(raw.double(), dim=-1)

    def forward(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, all_hypotheses: bool = False,
                probabilities: bool = False) -> tuple[torch.Tensor, torch.Tensor] | dict[str, torch.Tensor]:
        """``(position, quaternion)`` of the best-scored hypothesis, or with ``all_hypotheses`` the
        dict of :func:`head_outputs`; with ``probabilities`` (grid heads), :meth:`rotation_probabilities`."""
        if probabilities:
            return self.rotation_probabilities(features, mu, sigma)
        position, raw = self._raw(features, mu, sigma)
        quats, scores = self._rotations(raw)
        if self.representation == "bins":
            out = {"position": position, "quaternion": quats[:, 0], "rotation_logits": raw}
        elif scores is None:
            out = {"position": position, "quaternion": quats[:, 0]}
        else:
            best = quats[torch.arange(quats.shape[0], device=quats.device), scores.argmax(dim=1)]
            out = {"position": position, "quaternion": best, "quaternions": quats, "rotation_scores": scores}
        return out if all_hypotheses else (out["position"], out["quaternion"])


def head_outputs(heads: PoseHeads, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor
                 ) -> dict[str, torch.Tensor]:
    """``position (B, 3)``, ``quaternion (B, 4)`` (the best-scored hypothesis) and, with more than one
    hypothesis, ``quaternions (B, M, 4)`` and ``rotation_scores (B, M)`` (logits) of ``heads``; with a
    rotation grid ("bins"), ``rotation_logits (B, N)``."""
    return heads(features, mu, sigma, all_hypotheses=True)
