#!/usr/bin/env bash
# Batch-1 latency of this checkout's estimator code against the code of git revision REV, on the same
# checkpoint, frames and assets (this checkout's), in alternating rounds of one process
# (scripts/latency_vs_revision.py: REV's vihope/ is imported under another name beside this one).
#
#   bash scripts/latency_vs_revision.sh REV [ROUNDS] [N] [THREADS]
#
# ROUNDS alternating rounds (default 5; the order swaps every round), N timed batch-1 calls of each
# code a round (default 200), THREADS torch threads (default: torch's, one a core). Prints each
# round's medians, then the summary: the medians, their ratio (this checkout / REV: below 1 = this
# checkout is faster), batch-32 throughput, and how closely the two codes' estimates agree.
# `vihope-bench latency --baseline` compares two checkpoints under one code; this compares two codes
# under one checkpoint.
set -euo pipefail
rev=${1:?usage: bash scripts/latency_vs_revision.sh REV [ROUNDS] [N] [THREADS]}
root=$(cd "$(dirname "$0")/.." && pwd)
exec "$root/.venv/bin/python" "$root/scripts/latency_vs_revision.py" "$rev" --rounds "${2:-5}" \
    --per-round "${3:-200}" ${4:+--threads "$4"}
