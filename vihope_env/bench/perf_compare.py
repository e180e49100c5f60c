"""``vihope-bench perf-compare``: env.step/s of the ``vihope_env`` this Python imports against another checkout's, paired.

Each checkout's environment runs in its own server process (the other one imported through
``PYTHONPATH``); blocks of steps alternate between the two, and the speed-up is the median of the
per-pair ratios, which the host's load drift hits alike (the same pairing as ``perf``'s peer).
Typical use, against the last release::

    git worktree add /tmp/base <commit>
    vihope-bench perf-compare --baseline /tmp/base
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from vihope_env.bench.block_server import BLOCK_LOOP, BlockServer

__all__ = ["compare_checkouts", "add_perf_compare_command", "PHYSICS_TACTILE"]

PHYSICS_TACTILE = {"modalities": ["tactile", "proprio"]}

_SERVER = r"""
import json, sys, time
import numpy as np
import gymnasium as gym
import vihope_env
env = gym.make("ViHOPE-InHand-v0", max_episode_steps=10**9, **json.loads(sys.argv[1]))
env.reset(seed=0)
zero = np.zeros(env.action_space.shape, np.float32)
for _ in range(50):
    env.step(zero)
print(json.dumps({"package": vihope_env.__file__}), flush=True)
""" + BLOCK_LOOP


def _env_server(checkout: Path | None, make_kwargs: dict[str, Any], cwd: str) -> BlockServer:
    """One checkout's env (None: the one this Python imports) in a child process run in ``cwd``."""
    env = dict(os.environ)
    if checkout is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(checkout), *filter(None, [env.get("PYTHONPATH")])])
    return BlockServer([sys.executable, "-c", _SERVER, json.dumps(make_kwargs)],
                       f"the environment of {checkout or 'this checkout'} did not start", env=env, cwd=cwd)


def compare_checkouts(baseline: str | Path, pairs: int = 30, steps: int = 300,
                      make_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Paired env.step/s of this checkout and of ``baseline`` (a source tree holding ``vihope_env/``).

    Args:
        baseline: the other checkout's root folder.
        pairs, steps: alternating blocks, ``steps`` env steps each (only ``env.step`` is timed).
        make_kwargs: ``gym.make`` options of both envs, JSON-serialisable (None: physics + tactile,
            ``{"modalities": ["tactile", "proprio"]}``; ``{}``: the full observation).
    Returns:
        Medians of each side, the median per-pair speed-up (this over baseline) and its quartiles.
    """
    root = Path(baseline).expanduser().resolve()
    if not (root / "vihope_env" / "__init__.py").is_file():
        raise ValueError(f"baseline must be a checkout holding vihope_env/__init__.py; not found under {root}")
    if isinstance(pairs, bool) or not isinstance(pairs, int) or pairs < 1 or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"pairs and steps must be positive integers, got {pairs!r} and {steps!r}")
    import vihope_env

    if Path(vihope_env.__file__).resolve().parents[1] == root:
        raise ValueError(f"{root} is the checkout this Python imports; is this checkout the baseline?")
    make_kwargs = PHYSICS_TACTILE if make_kwargs is None else make_kwargs
    with tempfile.TemporaryDirectory() as cwd:   # not the repo: '' on sys.path must not shadow the checkout
        servers = [_env_server(root, make_kwargs, cwd)]
        try:
            servers.append(_env_server(None, make_kwargs, cwd))
            packages = [Path(server.hello["package"]).resolve() for server in servers]
            if packages[0] == packages[1]:
                raise ValueError(f"both sides imported {packages[1]}: is {root} this checkout?")
            rates: list[list[float]] = [[], []]
            for _ in range(pairs):
                for side, server in enumerate(servers):
                    rates[side].append(server.block(steps))
        finally:
            for server in servers:
                server.close()
    base, ours = np.array(rates[0]), np.array(rates[1])
    ratio = ours / base
    return {"baseline": str(root), "make_kwargs": make_kwargs, "pairs": pairs, "steps": steps,
            "baseline_steps_per_s": float(np.median(base)), "steps_per_s": float(np.median(ours)),
            "speedup_median": float(np.median(ratio)),
            "speedup_quartiles": [float(np.percentile(ratio, 25)), float(np.percentile(ratio, 75))]}


def add_perf_compare_command(sub) -> None:
    """Register ``perf-compare`` on the vihope-bench sub-parser."""
    p = sub.add_parser("perf-compare", help="env.step/s of this checkout against another checkout, paired")
    p.add_argument("--baseline", required=True, help="root of the other checkout (e.g. a git worktree)")
    p.add_argument("--pairs", type=int, default=30)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--full-observation", action="store_true",
                   help="compare the full observation (default: physics + tactile)")

    def _run(args: argparse.Namespace) -> int:
        kwargs = {} if args.full_observation else PHYSICS_TACTILE
        print(json.dumps(compare_checkouts(args.baseline, args.pairs, args.steps, kwargs), indent=2))
        return 0

    p.set_defaults(func=_run)
