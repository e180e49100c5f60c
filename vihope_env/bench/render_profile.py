"""Where a full-observation step's time goes (``vihope-bench perf --render-breakdown``).

Times, as medians over ``repeats`` rounds of ``steps`` each (ms): the whole ``env.step``; the
step without camera (physics + tactile + proprioception); the camera's pass A alone (RGB + depth,
:meth:`CameraRenderer.render` with ``mask=False, occlusion=False``) and both passes (A + the
segmentation pass B); and pass A with the hand's geoms hidden, which shows what drawing the hand
costs. On llvmpipe that last share barely changes with the image size: it is the per-vertex work of
the hand's 34 lit primitives (``vis.quality.numquads`` subdivisions each), not pixel fill.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

__all__ = ["render_breakdown"]


def _median_ms(fn: Callable[[], Any], steps: int, repeats: int) -> float:
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        rounds.append((time.perf_counter() - t0) / steps)
    return float(np.median(rounds) * 1e3)


def render_breakdown(steps: int = 100, repeats: int = 5, image_size: tuple[int, int] = (128, 128)) -> dict[str, float]:
    """The breakdown above (ms) at ``image_size`` (width, height), scripted trajectory, zero actions."""
    import gymnasium as gym
    import vihope_env  # noqa: F401

    out: dict[str, float] = {}
    for label, modalities in (("step_full_observation_ms", None), ("step_without_camera_ms", ("tactile", "proprio"))):
        kwargs = {} if modalities is None else {"modalities": modalities}
        env = gym.make("ViHOPE-InHand-v0", max_episode_steps=10 ** 9, image_size=image_size, **kwargs)
        env.reset(seed=0)
        zero = np.zeros(env.action_space.shape, np.float32)
        out[label] = _median_ms(lambda: env.step(zero), steps, repeats)
        if modalities is None:
            base = env.unwrapped
            cam, data, model = base.camera, base.sim.data, base.sim.model
            out["pass_a_rgb_depth_ms"] = _median_ms(lambda: cam.render(data, mask=False, occlusion=False),
                                                    steps, repeats)
            out["passes_a_b_ms"] = _median_ms(lambda: cam.render(data), steps, repeats)
            hand = np.asarray(base.sim.hand_geom_ids)
            alpha = model.geom_rgba[hand, 3].copy()
            model.geom_rgba[hand, 3] = 0.0                      # fully transparent geoms are not drawn
            try:
                out["pass_a_hand_hidden_ms"] = _median_ms(lambda: cam.render(data, mask=False, occlusion=False),
                                                          steps, repeats)
            finally:
                model.geom_rgba[hand, 3] = alpha
            out["hand_drawing_ms"] = out["pass_a_rgb_depth_ms"] - out["pass_a_hand_hidden_ms"]
        env.close()
    out["image_width"], out["image_height"] = float(image_size[0]), float(image_size[1])
    return out
