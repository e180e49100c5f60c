#!/usr/bin/env bash
# Set up (if needed) and run the main job: the quick tracking benchmark on the shipped checkpoint.
# Extra arguments go to `vihope-bench track` (e.g. --suite standard).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export MUJOCO_GL=${MUJOCO_GL:-egl}
vihope-bench track --suite quick "$@"
