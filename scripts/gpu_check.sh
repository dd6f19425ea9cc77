#!/usr/bin/env bash
# GPU check of the Wan2.2 inference and training paths with Wan2.2-shaped random-weight models (nothing downloaded):
# bf16 inference at 832x480 x 81 frames with model offload off and on, 20 training steps with gradient
# checkpointing; prints peak memory, step time and whether the LoRA moved. See scripts/gpu_check.py.
#   bash scripts/gpu_check.sh [--layouts ti2v,a14b] [--blocks 2] [--steps 4] [--train-steps 20]
#   bash scripts/gpu_check.sh --tiny      # CPU, tiny models: runs in the test suite
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
export WANDB_MODE=${WANDB_MODE:-offline} HF_HUB_OFFLINE=1 PYTHONWARNINGS=${PYTHONWARNINGS:-ignore}
exec "$PY" scripts/gpu_check.py "$@"
