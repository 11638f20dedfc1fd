#!/usr/bin/env bash
# Simulate and convert the data that docs/RESULTS.md scores, into data/ (~5 min on 2 cores):
#   bash scripts/make_eval_data.sh [WHAT...]
# WHAT (default all): split (KITTI 06-10 drives -> data/bags/simNN, the validation and
# test split), eval (the validation sets of the auto table -> data/eval/bag_*), real (the
# shared real wide-FOV scans -> data/bags/balm_all, when ../shared/data holds them), heldout
# (a wide-FOV hand-held and a small-robot set of other seeds, scored after every choice ->
# data/eval/bag_wide_test, data/eval/bag_robot_test; not in the default). A set whose bag
# exists is kept.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
BIN=${BIN:-$ROOT/.venv/bin}
IR="$BIN/integer-ros"
PY="$BIN/python"
SHARED=${SHARED:-$ROOT/../shared/data}
WHAT=("$@")
[[ ${#WHAT[@]} -eq 0 ]] && WHAT=(split eval real)

bag() {  # bag SEQ_DIR BAG: convert once
  [[ -d "$2" ]] || "$IR" convert-kitti "$1" "$2"
}

simset() {  # simset NAME SIMULATE_ARGS...: data/eval/NAME and its bag data/eval/bag_NAME, once
  local name=$1
  shift
  [[ -d data/eval/bag_$name ]] && return
  "$IR" simulate "data/eval/$name" "$@" --quiet
  bag "data/eval/$name" "data/eval/bag_$name"
}

for w in "${WHAT[@]}"; do
  case "$w" in
    split)
      for s in 06 07 08 09 10; do
        [[ -d data/bags/sim$s ]] && continue
        "$IR" simulate "data/sim/$s" --trajectory "kitti:$s" --seed $(( (10#$s + 1) * 1000 )) \
          --frames 200 --quiet
        bag "data/sim/$s" "data/bags/sim$s"
      done ;;
    eval)
      simset sim06 --trajectory kitti:06 --seed 7000 --frames 140
      [[ -d data/eval/bag_sim06_turned ]] || {
        "$PY" scripts/turn_sequence.py data/eval/sim06 data/eval/sim06_turned 6
        bag data/eval/sim06_turned data/eval/bag_sim06_turned; }
      simset os128 --config config/sim_os128.yaml --seed 979 --frames 140
      simset wide --config config/sim_wide_handheld.yaml --seed 977 --frames 80 \
        --set trajectory.rate_hz=2
      simset robot --config config/sim_robot.yaml --seed 978 --frames 80 \
        --set trajectory.rate_hz=2 ;;
    heldout)
      simset wide_test --config config/sim_wide_handheld.yaml --seed 987 --frames 80 \
        --set trajectory.rate_hz=2
      simset robot_test --config config/sim_robot.yaml --seed 988 --frames 80 \
        --set trajectory.rate_hz=2 ;;
    real)
      if [[ -d "$SHARED/balm_unposed" ]]; then bag "$SHARED/balm_unposed" data/bags/balm_all
      else echo "no $SHARED/balm_unposed: the real wide-FOV bag is skipped"; fi ;;
    *) echo "unknown set '$w' (split, eval, real, heldout)" >&2; exit 2 ;;
  esac
done
