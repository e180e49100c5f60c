"""Turn an environment observation into the estimator's input frame."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from vihope.frame import VisuoTactileFrame

__all__ = ["frame_from_obs"]


def frame_from_obs(obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> VisuoTactileFrame:
    """A :class:`vihope.VisuoTactileFrame` from one ``ViHOPE-InHand-v0`` observation and its info.

    Needs the ``rgb``, ``depth`` and ``mask`` modalities; tactile points are taken when present
    (only taxels in contact). Raises ``KeyError`` naming a missing modality.
    """
    missing = [k for k in ("rgb", "depth", "mask") if k not in obs]
    if missing:
        raise KeyError(f"frame_from_obs needs observation keys {missing}; create the env with "
                       f"modalities including {missing}")
    if "intrinsics" not in info:
        raise KeyError("frame_from_obs needs info['intrinsics'] (the env's reset/step info)")
    if "tactile_points" in obs and "tactile_mask" in obs:
        tactile = np.asarray(obs["tactile_points"])[np.asarray(obs["tactile_mask"]).astype(bool)]
    else:
        tactile = np.zeros((0, 3), np.float32)
    return VisuoTactileFrame(rgb=np.asarray(obs["rgb"]), depth=np.asarray(obs["depth"]),
                             mask=np.asarray(obs["mask"]), K=np.asarray(info["intrinsics"]),
                             tactile_points=tactile, object_name=info.get("object_name"))
