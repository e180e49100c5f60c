"""ViHOPE-Env: a MuJoCo/Gymnasium world of a tactile four-fingered hand holding an object in front
of an RGB-D camera. ``import vihope_env`` registers ``ViHOPE-InHand-v0`` with Gymnasium."""

from vihope_env.gl_backend import ensure_gl_backend

ensure_gl_backend()

from vihope_env.registration import ENV_IDS, register_envs  # noqa: E402

register_envs()


def __getattr__(name: str):
    # Lazy imports keep `import vihope_env` light (no MuJoCo until an env is made).
    if name == "frame_from_obs":
        from vihope_env.frames import frame_from_obs
        return frame_from_obs
    if name == "InHandEnv":
        from vihope_env.env import InHandEnv
        return InHandEnv
    raise AttributeError(f"module 'vihope_env' has no attribute {name!r}")


__all__ = ["ENV_IDS", "register_envs", "frame_from_obs", "InHandEnv"]
__version__ = "0.1.0"
