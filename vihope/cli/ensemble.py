"""``vihope-ensemble``: one checkpoint averaging the pose heads of several refit runs of one snapshot.

Example::

    vihope-ensemble --out runs/ens/model.pt runs/refit_s0/model.pt runs/refit_s1/model.pt runs/refit_s2/model.pt
    vihope-ensemble --extract 0 --out runs/member0.pt vihope_default     # one member back out, alone
"""

from __future__ import annotations

import argparse
import sys

from vihope.checkpoint import save_checkpoint
from vihope.ensemble import extract_head_member, merge_head_members

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vihope-ensemble``."""
    p = argparse.ArgumentParser(prog="vihope-ensemble", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("members", nargs="+", help="member checkpoints (model.pt of refit runs of one snapshot); with "
                   "--extract, the one ensemble checkpoint (a file or a shipped name)")
    p.add_argument("--out", required=True, help="checkpoint file to write (atomically)")
    p.add_argument("--inlier-deg", type=float, default=90.0,
                   help="the rotation averages the members within this angle of the medoid member (0-180)")
    p.add_argument("--extract", type=int, default=None, metavar="K",
                   help="instead of merging: write member K (0-based) of the one ensemble given, as a one-head checkpoint")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        command = " ".join(["vihope-ensemble", *(argv if argv is not None else sys.argv[1:])])
        if args.extract is None:
            payload = merge_head_members(args.members, args.inlier_deg, command=command)
        elif len(args.members) != 1:
            raise ValueError(f"--extract takes one ensemble checkpoint, got {len(args.members)}: {args.members}")
        else:
            payload = extract_head_member(args.members[0], args.extract, command=command)
    except (ValueError, FileNotFoundError) as e:
        print(f"vihope-ensemble: {e}", file=sys.stderr)
        return 2
    save_checkpoint(args.out, payload)
    if args.extract is None:
        print(f"wrote {args.out}: {len(args.members)} pose-head members")
    else:
        print(f"wrote {args.out}: member {args.extract} of {args.members[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
