"""Memory a dataset split takes once loaded (the README's "Memory" note under "Data and training").

Usage: ``python scripts/probe_dataset_memory.py DATA [--split train] [--no-targets]``

Prints the frames, the resident memory the load added (MiB, and KiB a frame), the peak resident
memory during the load, the bytes of the arrays themselves and the load time. Run it in a fresh
process: the resident figures are the process's (Linux ``/proc/self/statm``).
"""

from __future__ import annotations

import argparse
import resource
import time

from vihope.data.dataset import VisuoTactileDataset


def resident_mib() -> float:
    """This process's resident memory, MiB (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", help="dataset folder (manifest.json, shards)")
    ap.add_argument("--split", default="train", choices=("train", "val", "test"))
    ap.add_argument("--no-targets", action="store_true", help="skip the complete-shape voxels (pose-only evaluation)")
    args = ap.parse_args()
    before, start = resident_mib(), time.perf_counter()
    ds = VisuoTactileDataset(args.data, args.split, compute_targets=not args.no_targets)
    seconds = time.perf_counter() - start
    n, added = len(ds), resident_mib() - before
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - before        # ru_maxrss: KiB on Linux
    arrays = sum(t.element_size() * t.nelement() for t in ds.data.values())
    arrays += 0 if ds._packed is None else ds._packed.nbytes
    print(f"{args.data} {args.split}: {n} frames loaded in {seconds:.0f} s")
    print(f"resident +{added:.0f} MiB ({added * 1024 / n:.1f} KiB a frame), peak +{peak:.0f} MiB")
    print(f"arrays {arrays / 2 ** 20:.0f} MiB ({arrays / 1024 / n:.1f} KiB a frame)")


if __name__ == "__main__":
    main()
