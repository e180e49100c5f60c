"""ViHOPE-Env: a MuJoCo/Gymnasium world of a tactile four-fingered hand holding an object in front of an RGB-D camera."""

from vihope_env.gl_backend import ensure_gl_backend

ensure_gl_backend()
