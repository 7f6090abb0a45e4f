#!/usr/bin/env bash
# Two checkouts of jepax, A then B, each training Visual and JEPA-x side by side at one torch
# thread for N steps on one corpus: the demo's condition (jobs=2), the real loader included.
#
# Usage: bash benchmarks/train_ab.sh <checkout A> <checkout B> <corpus> [steps=60]
#   e.g. git worktree add /tmp/old <commit>; bash benchmarks/train_ab.sh /tmp/old . runs/demo-tworoom/corpus
#
# PRESET=smoke (default tiny) for a quick check of the script itself (tests/test_benchmarks.py).
# Prints the wall seconds of each (checkout, arm), start-up (~15 s) and one validation included,
# and the B / A ratio per arm. Uses this checkout's .venv (same torch for both).
set -euo pipefail
A=$(cd "$1" && pwd); B=$(cd "$2" && pwd); CORPUS=$3; STEPS=${4:-60}; PRESET=${PRESET:-tiny}
PY=$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python
OUT=$(mktemp -d)
declare -A T
for side in A B; do
  src=${!side}
  for arm in visual jepax; do
    ( s=$(date +%s.%N)
      PYTHONPATH=$src/src OMP_NUM_THREADS=1 "$PY" -m jepax.cli train arm=$arm data="$CORPUS" \
        preset="$PRESET" out="$OUT/$side-$arm" train.steps="$STEPS" train.val_points=1 \
        train.progress=false train.logger=none > "$OUT/$side-$arm.log" 2>&1 \
        || { echo "train $arm ($side) failed:"; tail -5 "$OUT/$side-$arm.log"; exit 1; }
      echo "$(echo "$(date +%s.%N) - $s" | bc)" > "$OUT/$side-$arm.time" ) &
  done
  wait
  for arm in visual jepax; do T[$side-$arm]=$(cat "$OUT/$side-$arm.time"); done
done
for arm in visual jepax; do
  printf '%-7s A %7.1f s   B %7.1f s   B/A %.3f\n' "$arm" "${T[A-$arm]}" "${T[B-$arm]}" \
    "$(echo "${T[B-$arm]} / ${T[A-$arm]}" | bc -l)"
done
rm -rf "$OUT"
