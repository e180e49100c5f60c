#!/usr/bin/env bash
# A separate venv with the peer environment (Gymnasium-Robotics needs mujoco <= 3.11, which the
# main venv does not have) so `vihope-bench perf` can time it in the same run.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv-peer/bin/python ] || "$PY" -m venv .venv-peer
.venv-peer/bin/pip install -q "gymnasium-robotics>=1.3" "mujoco>=3.2,<3.12"
echo "peer venv ready: .venv-peer/bin/python"
