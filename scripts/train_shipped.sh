#!/usr/bin/env bash
# Rebuild every shipped checkpoint and the tuned filter from scratch on a CPU machine (the commands
# that made assets/; see assets/checkpoints/MODEL_CARD.md for times and metrics).
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
export MUJOCO_GL=${MUJOCO_GL:-egl}
DATA=data/vihope_default
vihope-data generate --out "$DATA" --workers 2 --seed 0
common=(--data "$DATA" --preset default --pose-epochs 12 --e2e-epochs 10 --threads 1 --no-progress)
vihope-train "${common[@]}" --out runs/vihope_default --export assets/checkpoints/vihope_default.pt
vihope-train "${common[@]}" --out runs/vita --model vita --export assets/checkpoints/vita.pt
vihope-train "${common[@]}" --out runs/no_shape_completion --ablation no_shape_completion \
             --export assets/checkpoints/no_shape_completion.pt
vihope-train --data "$DATA" --preset default --pose-epochs 12 --e2e-epochs 10 --threads 2 --no-progress \
             --out runs/no_tactile --ablation no_tactile --export assets/checkpoints/no_tactile.pt
vihope-train --data "$DATA" --preset default --pose-epochs 6 --e2e-epochs 4 --threads 1 --no-progress \
             --out runs/densefusion --model densefusion --export assets/checkpoints/densefusion.pt
vihope-train --data "$DATA" --preset default --ae-epochs 6 --gan-epochs 4 --threads 1 --no-progress \
             --out runs/voxel_cnn --model voxel_cnn --export assets/checkpoints/voxel_cnn.pt
vihope-eval --data "$DATA" --split test --out runs/eval_test --threads 2 --checkpoint assets/checkpoints/*.pt
vihope-bench tune-filter --suite quick --out assets/filter/pose_filter_tuned.json
