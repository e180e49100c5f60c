"""``vihope-render``: roll one episode and write a GIF/MP4 of RGB, depth, mask and the tactile pads."""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vihope-render", description=__doc__)
    parser.add_argument("--object", default="mustard_bottle", help="default object name")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--trajectory", default="mixed")
    parser.add_argument("--tactile-resolution", type=int, default=8)
    parser.add_argument("--out", default="runs/episode.gif", help="output .gif or .mp4")
    parser.add_argument("--fps", type=int, default=10)
    args = parser.parse_args(argv)

    import gymnasium as gym
    import vihope_env  # noqa: F401  (registers the env)
    from vihope_env.video import compose_panel, write_video

    env = gym.make("ViHOPE-InHand-v0", object_name=args.object, trajectory=args.trajectory,
                   tactile_resolution=args.tactile_resolution, max_episode_steps=args.steps)
    obs, info = env.reset(seed=args.seed)
    frames = [compose_panel(obs)]
    occl, contacts = [info["occlusion"]], [info["n_tactile_contacts"]]
    zero = np.zeros(env.action_space.shape, np.float32)
    t0 = time.perf_counter()
    n = 0
    for _ in range(args.steps):
        obs, _, terminated, truncated, info = env.step(zero)
        n += 1
        frames.append(compose_panel(obs))
        occl.append(info["occlusion"])
        contacts.append(info["n_tactile_contacts"])
        if terminated or truncated:
            break
    dt = time.perf_counter() - t0
    path = write_video(frames, args.out, fps=args.fps)
    env.close()
    occ = np.asarray(occl, float)
    print(f"wrote {path} ({len(frames)} frames); {n / dt:.1f} env.step/s with rendering; "
          f"occlusion {np.nanmin(occ):.2f}..{np.nanmax(occ):.2f}; tactile contacts "
          f"{min(contacts)}..{max(contacts)}; ended: {'dropped' if terminated else 'trajectory end'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
