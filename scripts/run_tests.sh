#!/usr/bin/env bash
# Set up (if needed) and run the default test suite. Extra arguments go to pytest (e.g. --runslow).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export MUJOCO_GL=${MUJOCO_GL:-egl}
# The suite writes up to ~0.3 GB under the temp folder at once; say so up front when the disk is short.
tmp_dir=${TMPDIR:-/tmp}
free_mb=$(df -Pm "$tmp_dir" | awk 'NR==2 {print $4}')
echo "[tests] ${free_mb} MB free under $tmp_dir"
if [ "${free_mb:-0}" -lt 1024 ]; then
  echo "[tests] warning: under 1 GB free under $tmp_dir; tests that train and save checkpoints may fail" \
       "with 'No space left on device' (set TMPDIR to a roomier folder)" >&2
fi
python -m pytest -q "$@"
