#!/usr/bin/env bash
# Batch-1 latency of this checkout's estimator code against the code of git revision REV, on the same
# checkpoint, frames and assets (this checkout's), in alternating processes (`vihope-bench latency`).
#
#   bash scripts/latency_vs_revision.sh REV [PAIRS] [N] [THREADS]
#
# PAIRS alternating pairs of runs (default 5; the order swaps every pair), N timed calls a run
# (default 200), THREADS torch threads in both (OMP_NUM_THREADS; default: torch's, one a core).
# Prints each run's batch-1 median and batch-32 throughput, then the median over
# pairs of (this checkout / REV): below 1 = this checkout is faster. `vihope-bench latency
# --baseline` compares two checkpoints under one code; this compares two codes under one checkpoint.
set -euo pipefail
rev=${1:?usage: bash scripts/latency_vs_revision.sh REV [PAIRS] [N] [THREADS]}
pairs=${2:-5}
n=${3:-200}
if [ -n "${4:-}" ]; then export OMP_NUM_THREADS=$4; fi
root=$(cd "$(dirname "$0")/.." && pwd)
py="$root/.venv/bin/python"
old=$(mktemp -d)
results=$(mktemp)
trap 'rm -rf "$old" "$results"' EXIT
git -C "$root" archive "$rev" vihope vihope_env | tar -x -C "$old"
export VIHOPE_DATA_ROOT="$root"     # both codes read this checkout's assets/ and tasks/

run() {   # run LABEL CODE_ROOT: one `vihope-bench latency` run, one line "LABEL median_ms fps"
    PYTHONPATH="$2" "$py" -m vihope_env.cli.bench latency -n "$n" \
        --checkpoint "$root/assets/checkpoints/vihope_default.pt" |
        "$py" -c 'import json, sys; e = json.load(sys.stdin)["estimator"]
print(sys.argv[1], e["median_ms_batch1"], e["throughput_fps_batch_B"])' "$1"
}

for ((i = 0; i < pairs; i++)); do
    if ((i % 2)); then run rev "$old" >> "$results"; run here "$root" >> "$results"
    else run here "$root" >> "$results"; run rev "$old" >> "$results"; fi
    tail -n 2 "$results"
done
"$py" - "$results" "$rev" <<'EOF'
import sys
import numpy as np
rows = [line.split() for line in open(sys.argv[1])]
here = np.array([float(r[1]) for r in rows if r[0] == "here"]); old = np.array([float(r[1]) for r in rows if r[0] == "rev"])
fps_here = np.array([float(r[2]) for r in rows if r[0] == "here"]); fps_old = np.array([float(r[2]) for r in rows if r[0] == "rev"])
ratio = here / old
print(f"batch-1 median: this checkout {np.median(here):.2f} ms, {sys.argv[2]} {np.median(old):.2f} ms; "
      f"ratio {np.median(ratio):.3f} (range {ratio.min():.3f}-{ratio.max():.3f} over {len(ratio)} pairs); "
      f"batch-32 throughput {np.median(fps_here):.0f} against {np.median(fps_old):.0f} frames/s")
EOF
