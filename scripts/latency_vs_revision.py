"""Batch-1 latency of this checkout's estimator code against git revision REV's, in one process.

    python scripts/latency_vs_revision.py REV [--rounds R] [--per-round N] [--threads T]

REV's ``vihope/`` package is extracted with ``git archive`` and imported under another name
(``_vihope_rev``, its own imports rewritten to it), so that both codes run on this checkout's
checkpoint and frames in alternating rounds of one process (:func:`vihope.timing.compare_latency`,
the order swapping every round). Load drifts on a shared host then hit both codes alike, which
alternating whole processes did not manage (session 23's two runs of 7 and 9 process pairs read
1.00 and 0.90). ``vihope`` never imports the simulator (DESIGN.md), so renaming it alone is enough;
the frames come from this checkout's simulator. Prints one line a round, then the summary: the
medians, their ratio (this checkout / REV; below 1 = this checkout is faster) and how closely the two
codes' estimates agree on the frames.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REV_PACKAGE = "_vihope_rev"
_IMPORT = re.compile(r"\b(from|import)(\s+)vihope(?=[.\s])")


def extract_revision(rev: str, dest: Path, repo: Path = REPO) -> None:
    """Write REV's ``vihope/`` under ``dest/_vihope_rev/`` with its imports pointing there."""
    archive = subprocess.run(["git", "-C", str(repo), "archive", rev, "vihope"], capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"git archive {rev} vihope failed: {archive.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        # the "data" filter where this Python has it (3.10.12+, 3.11.4+); the archive is this repo's own
        tar.extractall(dest, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    (dest / "vihope").rename(dest / REV_PACKAGE)
    for path in (dest / REV_PACKAGE).rglob("*.py"):
        path.write_text(_IMPORT.sub(lambda m: f"{m.group(1)}{m.group(2)}{REV_PACKAGE}", path.read_text()))


class RevisionEstimator:
    """REV's estimator behind this checkout's frames: each frame is converted once to REV's frame class."""

    def __init__(self, estimator, frame_class) -> None:
        self.estimator, self.frame_class, self._frames = estimator, frame_class, {}

    def _convert(self, frame):
        if id(frame) not in self._frames:
            fields = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
            self._frames[id(frame)] = (frame, self.frame_class(**fields))    # held: its id is not reused
        return self._frames[id(frame)][1]

    def estimate(self, frame):
        return self.estimator.estimate(self._convert(frame))

    def estimate_batch(self, frames):
        return self.estimator.estimate_batch([self._convert(f) for f in frames])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("rev", help="git revision whose estimator code is the baseline")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds (the order swaps every round)")
    parser.add_argument("--per-round", type=int, default=200, help="timed batch-1 calls of each code a round")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, one a core)")
    parser.add_argument("--batch-size", type=int, default=32, help="frames recorded; the throughput batch")
    args = parser.parse_args(argv)
    os.environ.setdefault("VIHOPE_DATA_ROOT", str(REPO))       # both codes read this checkout's assets
    import numpy as np
    import torch

    from vihope.estimator import ViHOPE
    from vihope.metrics import angular_error_deg
    from vihope.timing import compare_latency
    from vihope_env.bench.latency import collect_frames

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    checkpoint = REPO / "assets/checkpoints/vihope_default.pt"
    with tempfile.TemporaryDirectory() as tmp:
        extract_revision(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        rev_estimator = __import__(f"{REV_PACKAGE}.estimator", fromlist=["ViHOPE"]).ViHOPE
        rev_frame = __import__(f"{REV_PACKAGE}.frame", fromlist=["VisuoTactileFrame"]).VisuoTactileFrame
        here, rev = ViHOPE.from_checkpoint(checkpoint), RevisionEstimator(rev_estimator.from_checkpoint(checkpoint), rev_frame)
        frames = collect_frames(args.batch_size)
        a, b = [here.estimate(f) for f in frames], [rev.estimate(f) for f in frames]
        shift_m = max(float(np.abs(x.position - y.position).max()) for x, y in zip(a, b))
        turn_deg = float(angular_error_deg(np.stack([x.quaternion for x in a]), np.stack([y.quaternion for y in b])).max())
        res = compare_latency(here, rev, frames, rounds=args.rounds, per_round=args.per_round)
    for i, (x, y) in enumerate(zip(res["candidate"]["round_medians_ms"], res["baseline"]["round_medians_ms"])):
        print(f"round {i}: this checkout {x:.2f} ms, {args.rev} {y:.2f} ms")
    lo, hi = res["ratio_range"]
    print(f"batch-1 median: this checkout {res['candidate']['median_ms_batch1']:.2f} ms, {args.rev} "
          f"{res['baseline']['median_ms_batch1']:.2f} ms; ratio {res['ratio_median']:.3f} (range {lo:.3f}-{hi:.3f} "
          f"over {args.rounds} rounds in one process, {res['torch_threads']} threads); batch-{len(frames)} throughput "
          f"{res['candidate']['throughput_fps_batch_B']:.0f} against {res['baseline']['throughput_fps_batch_B']:.0f} "
          f"frames/s; estimates agree to {shift_m:.1e} m and {turn_deg:.1e} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
