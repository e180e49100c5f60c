"""Headless GL choices: the MuJoCo backend and llvmpipe's thread count (pure decisions, then a real
render in fresh processes: the thread count changes speed, never a pixel)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from vihope_env.gl_backend import SINGLE_THREAD_MAX_PIXELS, choose_gl_backend, choose_llvmpipe_threads


def test_backend_keeps_the_users_choice_then_prefers_egl():
    assert choose_gl_backend({"MUJOCO_GL": "osmesa"}, has_egl=True, has_osmesa=True) == "osmesa"
    assert choose_gl_backend({"DISPLAY": ":0"}, has_egl=True, has_osmesa=True) is None
    assert choose_gl_backend({}, has_egl=True, has_osmesa=True) == "egl"
    assert choose_gl_backend({}, has_egl=False, has_osmesa=True) == "osmesa"
    assert choose_gl_backend({}, has_egl=False, has_osmesa=False) is None


def test_llvmpipe_threads_single_for_small_images_and_the_users_value_kept():
    assert choose_llvmpipe_threads({}, 128, 128) == "0"
    assert 128 * 128 <= SINGLE_THREAD_MAX_PIXELS < 256 * 256
    assert choose_llvmpipe_threads({}, 256, 256) is None
    assert choose_llvmpipe_threads({"LP_NUM_THREADS": "2"}, 128, 128) == "2"


_RENDER = r"""
import hashlib, json, os
import numpy as np, gymnasium as gym, vihope_env
env = gym.make("ViHOPE-InHand-v0", object_name="banana")
obs, _ = env.reset(seed=1)
h = hashlib.sha256(obs["rgb"].tobytes() + obs["depth"].tobytes() + obs["mask"].tobytes()).hexdigest()
print(json.dumps({"threads": os.environ.get("LP_NUM_THREADS"), "hash": h}))
"""


def _render(lp_threads: str | None) -> dict:
    environ = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    if lp_threads is not None:
        environ["LP_NUM_THREADS"] = lp_threads
    out = subprocess.run([sys.executable, "-c", _RENDER], env=environ, capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_thread_count_is_set_for_small_renders_and_changes_no_pixel():
    default, threaded = _render(None), _render("2")
    assert default["threads"] == "0" and threaded["threads"] == "2"
    assert default["hash"] == threaded["hash"]
