"""Arguments shared by the CLIs that fit a stage after the heads on frozen networks (``vihope-chooser``, ``vihope-refiner``)."""

from __future__ import annotations

import argparse

__all__ = ["add_fit_arguments", "eval_pairs"]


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
