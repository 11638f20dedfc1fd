#!/usr/bin/env bash
# Train the student on one CUDA GPU in about 10 minutes, from this repository alone:
#   bash scripts/train_gpu.sh OUT
# 1. simulates a mix of sensors and motions (HDL-64 and 128-beam car drives with large
#    turns, a wide-FOV hand-held sensor and a small robot in small cluttered scenes,
#    an HDL-32 drive; plus HDL-64 along real KITTI trajectories when their poses are at
#    $KITTI_POSES, default ../shared/data/kitti_gt_poses) into $DATA (default OUT/data),
# 2. runs the recipe config/train_gpu.yaml (STI, then teacher-student with FGCM, ABCont,
#    MDS, rotation augmentation) with wall-clock caps per stage,
# 3. leaves OUT/student.pt (load it with --weights OUT/student.pt), OUT/teacher_sti.pt,
#    OUT/snapshots/, OUT/last.pt (rerun the same command to resume), OUT/log.csv.
# Knobs (environment): DEVICE (cuda | cpu: a CPU run, e.g. for a smoke test), STEPS (both
# stages' step count, e.g. 2), FRAMES (scans per simulated sequence, default 120),
# STI_SECONDS / TS_SECONDS (stage caps, default 150 / 270: with the simulation, ~9 min),
# DATA (simulated sequences and the frame cache, ~2 GB: put it outside OUT to keep OUT to
# the weights and logs), THREADS, PYTHON, EXTRA (more `--set key=value` arguments for
# integer-ros train), SIM_ONLY=1 (simulate the mix into $DATA and stop, e.g. for
# config/distill_allround50.yaml).
set -euo pipefail

OUT=${1:?usage: bash scripts/train_gpu.sh OUT}
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [[ -z "${PYTHON:-}" ]]; then
  PYTHON=python3
  [[ -x "$ROOT/.venv/bin/python" ]] && PYTHON="$ROOT/.venv/bin/python"
fi
DEVICE=${DEVICE:-cuda}
FRAMES=${FRAMES:-120}
STI_SECONDS=${STI_SECONDS:-150}
TS_SECONDS=${TS_SECONDS:-270}
DATA=${DATA:-$OUT/data}
SIM_ONLY=${SIM_ONLY:-0}
KITTI_POSES=${KITTI_POSES:-$ROOT/../shared/data/kitti_gt_poses}
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
export INTEGER_ROS_KITTI_POSES="$KITTI_POSES"

missing=$("$PYTHON" - <<'PY'
import importlib.util
need = ["torch", "numpy", "open3d", "yaml", "tqdm", "matplotlib"]
print(" ".join(m for m in need if importlib.util.find_spec(m) is None))
PY
) || { echo "train_gpu: cannot run $PYTHON" >&2; exit 2; }
if [[ -n "$missing" ]]; then
  echo "train_gpu: $PYTHON lacks: $missing (pip install -r $ROOT/requirements.txt)" >&2
  exit 2
fi
if [[ "$DEVICE" == cuda* && "$SIM_ONLY" != 1 ]]; then
  if ! "$PYTHON" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "train_gpu: no CUDA device visible to torch ($("$PYTHON" -c 'import torch; print(torch.__version__)')):" \
         "this script trains on one CUDA GPU; DEVICE=cpu runs it on the CPU" >&2
    exit 2
  fi
fi
THREADS=${THREADS:-$(( $(nproc) < 8 ? $(nproc) : 8 ))}

mkdir -p "$OUT" "$DATA"
LOG="$OUT/train.log"
echo "train_gpu: device $DEVICE, $FRAMES scans per sequence, logs in $LOG" | tee -a "$LOG"

# name | simulator config | overrides: every sequence its own seed and scene
SEQS=(
  "hdl64_a|config/sim_hdl64.yaml|trajectory.source=procedural seed=101 trajectory.turn_every=60 trajectory.max_turn_deg=120"
  "hdl64_b|config/sim_hdl64.yaml|trajectory.source=procedural seed=102 scene.clutter_density=0.2"
  "os128|config/sim_os128.yaml|seed=111"
  "hdl32|config/sim_hdl32.yaml|seed=121 trajectory.max_turn_deg=150"
  "wide_a|config/sim_wide_handheld.yaml|seed=131"
  "wide_b|config/sim_wide_handheld.yaml|seed=132 sensor.preset=os128 sensor.max_range=60"
  "robot|config/sim_robot.yaml|seed=141"
)
if [[ -f "$KITTI_POSES/poses/00.txt" ]]; then
  SEQS+=("kitti00|config/sim_hdl64.yaml|trajectory.sequence=0 seed=1000"
         "kitti05|config/sim_hdl64.yaml|trajectory.sequence=5 seed=6000")
fi

simulate() {  # name config overrides...
  local name=$1 config=$2; shift 2
  local sets=()
  for kv in "$@"; do sets+=(--set "$kv"); done
  if [[ -f "$DATA/$name/times.txt" ]]; then return 0; fi  # done by an earlier run
  "$PYTHON" -m integer_ros simulate "$DATA/$name" --config "$ROOT/$config" \
    --frames "$FRAMES" --quiet --force "${sets[@]}" >> "$DATA/$name.log" 2>&1
}

pids=() names=() sources=()
for entry in "${SEQS[@]}"; do
  IFS='|' read -r name config overrides <<< "$entry"
  # shellcheck disable=SC2086  # the overrides are words
  simulate "$name" "$config" $overrides &
  pids+=($!) names+=("$name") sources+=(--source "$DATA/$name")
done
for k in "${!pids[@]}"; do
  if ! wait "${pids[$k]}"; then
    echo "train_gpu: simulating ${names[$k]} failed, see $DATA/${names[$k]}.log" >&2
    exit 1
  fi
done
echo "train_gpu: simulated ${#names[@]} sequences (${names[*]})" | tee -a "$LOG"
[[ "$SIM_ONLY" == 1 ]] && exit 0

sets=(--set "frames.cache_dir=$DATA/cache" --set "model.num_threads=$THREADS"
      --set "sti.max_seconds=$STI_SECONDS" --set "teacher_student.max_seconds=$TS_SECONDS")
if [[ -n "${STEPS:-}" ]]; then
  sets+=(--set "sti.steps=$STEPS" --set "teacher_student.steps=$STEPS"
         --set "pairs.ramp_steps=0" --set "log.checkpoint_every=1")
fi
# shellcheck disable=SC2206  # EXTRA holds whole words
extra=(${EXTRA:-})
for kv in "${extra[@]}"; do sets+=(--set "$kv"); done
resume=()
[[ -f "$OUT/last.pt" ]] && resume=(--resume)
"$PYTHON" -m integer_ros train --config "$ROOT/config/train_gpu.yaml" --device "$DEVICE" \
  --out "$OUT" "${sources[@]}" "${sets[@]}" "${resume[@]}" 2>&1 | tee -a "$LOG"
echo "train_gpu: weights in $OUT/student.pt" | tee -a "$LOG"
