"""What the CLIs that fit a stage after the heads on frozen networks share (``vihope-chooser``,
``vihope-refiner``): the fit arguments, the ``--eval`` pairs, and the run that writes the checkpoint."""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

from vihope.checkpoint import save_checkpoint

__all__ = ["add_fit_arguments", "eval_pairs", "run_checkpoint_command"]


def add_fit_arguments(parser: argparse.ArgumentParser, checkpoint_help: str) -> None:
    """``--checkpoint``, ``--data``, ``--split``, ``--eval`` and ``--out`` of a ``fit`` subcommand."""
    parser.add_argument("--checkpoint", default=None, help=checkpoint_help)
    parser.add_argument("--data", required=True, help="dataset folders, comma-separated, of frames the heads never saw")
    parser.add_argument("--split", default="train", help="the split of each --data folder (default train)")
    parser.add_argument("--eval", default="", help="root:split pairs, comma-separated, scored after training")
    parser.add_argument("--out", required=True, help="checkpoint file to write (atomically)")


def eval_pairs(text: str) -> list[tuple[str, str]]:
    """``[(root, split), ...]`` of an ``--eval`` value such as ``data/a:train,data/b:val``; ``ValueError``
    naming an entry that is not ``root:split``."""
    pairs = []
    for item in filter(None, text.split(",")):
        root, sep, split = item.rpartition(":")
        if not sep or not root or not split:
            raise ValueError(f"--eval entries are root:split (e.g. data/vihope_default:val), got {item!r}")
        pairs.append((root, split))
    return pairs


def run_checkpoint_command(prog: str, parser: argparse.ArgumentParser, argv: list[str] | None,
                           make: Callable[[argparse.Namespace, str], tuple[dict[str, Any], str]]) -> int:
    """Parse ``argv``, build the payload with ``make(args, command line)`` -> ``(payload, summary)``, write it
    to ``--out`` (atomically) and print the summary: exit status 0, or 2 with the error on stderr when
    ``make`` raises ``ValueError`` or ``FileNotFoundError``."""
    args = parser.parse_args(argv)
    command = " ".join([prog, *(argv if argv is not None else sys.argv[1:])])
    try:
        payload, done = make(args, command)
    except (ValueError, FileNotFoundError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    save_checkpoint(args.out, payload)
    print(f"wrote {args.out}: {done}")
    return 0
