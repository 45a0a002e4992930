#!/usr/bin/env bash
# The docking experiment with the paper's model (DP3, batch 128, 1024 points, 10 demos, 4 train docks) on
# a CUDA machine where ./scripts/setup.sh has run, one task after another; each task writes
# OUT/<task>/results.{json,md} and its plot (the five arms run as five processes, then merged).
#   ./scripts/experiment_gpu.sh [OUT] [TASKS] [dev|final]   (default exp-gpu, PickCube-v1, dev)
#
# Sized for a 15-minute lease of one H100/H200 with 16 CPU cores, one task (estimates, not measured: no
# GPU was lent while this was written; re-size from the first run's logs):
#   - ~2 min: the machine's start;
#   - ~3 min: every process records the 10 demos (~1 min) and builds its arm's data, simulator-validated
#     (the placements arms: 10 demos x 4 docks x 2 placements = 80 episodes at ~1.5 s);
#   - TRAIN_S (240 s): training, the five processes sharing the GPU. A 20-step train-bench of the paper's DP3
#     measures samples/s first and each model gets min(10000, TRAIN_S x steps/s / 5) optimizer steps
#     (10000 ~ the paper's 2000 epochs of the demos' ~600 frames at batch 128; the paper's budget itself
#     does not fit in a lease);
#   - ~6 min: evaluation on the CPU (ManiSkill renders there), each process 7 docks (source, 3 near, 3 far)
#     x 10 scenes (5 demo, 5 new) = 70 episodes at ~5 s, the five at once.
# One train seed and 15 episodes per unseen cell: the cpu scale (--scale cpu) is the one sized for the
# protocol's counts. Finished steps are reused: if the lease's 10-minute command limit cuts a run, the same
# command continues it.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-exp-gpu}"; TASKS="${2:-PickCube-v1}"; RANGE="${3:-dev}"; TRAIN_S="${TRAIN_S:-240}"
ARMS="dp3 dp3+translation dp3+dockanywhere dp3+placements dp3+dockanywhere+placements"
PY=.venv/bin/python; DA=.venv/bin/dockanywhere
$PY -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device')"
rate=$($DA train-bench --preset dp3 --device cuda --batch-size 128 --steps 20 2>/dev/null \
  | $PY -c "import json, sys; print(json.load(sys.stdin)[0]['samples_per_s'])")
STEPS=$($PY -c "print(max(200, min(10000, int($TRAIN_S * $rate / 128 / 5))))")
echo "DP3 trains at $rate samples/s alone: $STEPS optimizer steps per model"
for task in $TASKS; do
  pids=()
  for arm in $ARMS; do
    part="$OUT/$task/parts/${arm//+/_}"; mkdir -p "$part"
    OMP_NUM_THREADS=2 $DA experiment docking --task "$task" --scale paper --arms "$arm" --train-seeds 0 \
      --optimizer-steps "$STEPS" --placements 2 --near-docks 3 --far-docks 3 --demo-scenes 5 --new-scenes 5 \
      --scenes demo,new --seed-range "$RANGE" --device cuda --out "$part" --no-progress >"$part/log.txt" 2>&1 &
    pids+=($!)
  done
  for p in "${pids[@]}"; do wait "$p"; done
  $DA experiment merge "$OUT/$task"/parts/*/results.json --out "$OUT/$task"
done
