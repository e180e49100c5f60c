"""Registration of the environment ids with Gymnasium: one explicit, idempotent function."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "DEFAULT_EPISODE_STEPS", "register_envs"]

#: Steps of the default scripted trajectory (``TrajectoryConfig().n_steps``) = the time limit.
DEFAULT_EPISODE_STEPS = 100

#: id -> default keyword arguments.
ENV_IDS: dict[str, dict] = {
    "ViHOPE-InHand-v0": {},
    "ViHOPE-InHandRandomObject-v0": {"object_name": None},
}


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` (only ids not already registered; only our own)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point="vihope_env.env:InHandEnv", kwargs=dict(kwargs),
                     max_episode_steps=DEFAULT_EPISODE_STEPS)
