"""``vihope-bench``: speed (perf, perf-compare), estimator latency (latency) and the tracking benchmark (track)."""

from __future__ import annotations

import argparse
import json
import sys


def _perf(args: argparse.Namespace) -> int:
    if args.render_breakdown:
        from vihope_env.bench.render_profile import render_breakdown

        print(json.dumps(render_breakdown(steps=args.steps, repeats=args.repeats), indent=2))
        return 0
    from vihope_env.bench.perf import run_perf

    print(json.dumps(run_perf(args.peer_python, steps=args.steps, repeats=args.repeats), indent=2))
    return 0


def _drops(args: argparse.Namespace) -> int:
    from vihope_env.bench.perf import measure_drop_rate

    print(json.dumps(measure_drop_rate(args.seeds, args.trajectory), indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vihope-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("perf", help="env.step/s: physics+tactile, full observation, and the peer env")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--peer-python", default=None,
                   help="python with gymnasium-robotics + mujoco<=3.11 for the peer (default: this one)")
    p.add_argument("--render-breakdown", action="store_true",
                   help="instead: where a full-observation step's time goes (physics, GL passes, the hand's share)")
    p.set_defaults(func=_perf)
    d = sub.add_parser("drops", help="share of scripted trajectories that drop the object, per object")
    d.add_argument("--seeds", type=int, default=10)
    d.add_argument("--trajectory", default="mixed")
    d.set_defaults(func=_drops)
    for extra in _extra_commands():
        extra(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as e:   # bad suite, missing checkpoint or peer: say so, no traceback
        print(f"vihope-bench: error: {e}", file=sys.stderr)
        return 2


def _extra_commands():
    """Sub-commands that live in their own modules (latency, track)."""
    from vihope_env.bench.latency import add_latency_command
    from vihope_env.bench.perf_compare import add_perf_compare_command
    from vihope_env.bench.track import add_track_command
    from vihope_env.bench.tune import add_tune_command

    return [add_latency_command, add_perf_compare_command, add_track_command, add_tune_command]


if __name__ == "__main__":
    sys.exit(main())
