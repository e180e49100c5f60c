#!/usr/bin/env bash
# Set up everything ViHOPE-Env needs on a fresh Debian/Ubuntu machine (idempotent):
# headless GL packages, a virtual environment in .venv, CPU PyTorch, the project with its dev extra.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
for pkg in libegl1 libopengl0 libgl1-mesa-dri libosmesa6; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "[setup] installing headless GL packages: ${need_apt[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  # Another apt (a second setup, the system's own updates) may hold the dpkg lock: wait up to 5 min
  # for it instead of failing.
  lock_wait=(-o DPkg::Lock::Timeout=300)
  for attempt in 1 2 3; do
    if $SUDO apt-get "${lock_wait[@]}" update -qq \
       && DEBIAN_FRONTEND=noninteractive $SUDO apt-get "${lock_wait[@]}" install -y -qq "${need_apt[@]}" >/dev/null; then
      break
    fi
    [ "$attempt" -eq 3 ] && { echo "[setup] error: could not install ${need_apt[*]} with apt-get (see above)" >&2; exit 1; }
    echo "[setup] apt-get failed (attempt $attempt of 3); retrying in 20 s"
    sleep 20
  done
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if ! python -c "import torch" >/dev/null 2>&1; then
  # The CPU build on this machine's disk; elsewhere fall back to whatever torch pip resolves.
  echo "[setup] installing torch"
  pip install -q torch==2.13.0 || pip install -q "torch>=2.1"
fi
echo "[setup] installing vihope-env and its dependencies"
pip install -q -e ".[dev]"
echo "[setup] done"
