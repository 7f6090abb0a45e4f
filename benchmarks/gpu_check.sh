#!/usr/bin/env bash
# The paper-scale numbers of a GPU machine in one prepared run (~8 min on one H100): loader
# windows/s at 224 px per codec and worker count, paper-preset train windows/s for visual and
# jepax (compile off/on, in memory and through the loader, vs stable-worldmodel 0.1.1's LeWM),
# CEM 300 x 30 plan latency with the paper model, batched control, peak memory, and where the
# paper-preset step's time goes (benchmarks/train_step_profile.py).
#
#   bash benchmarks/gpu_check.sh                 # writes $OUT (default gpu_check/) *.json + log
#   OUT=/tmp/g STEPS=5 bash benchmarks/gpu_check.sh   # shorter
#
# Every step writes its JSON as it finishes, so a time limit keeps what was measured.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
J=${JEPAX:-.venv/bin/jepax}
OUT=${OUT:-gpu_check}
STEPS=${STEPS:-20}
WORKERS=${WORKERS:-16}
mkdir -p "$OUT"
exec > >(tee -a "$OUT/gpu_check.log") 2>&1
echo "== $(date -u +%FT%TZ) $(nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || echo no-gpu)"
t0=$SECONDS

# 1. A small 224-px tabletop corpus per codec (2 configurations x 24 clean episodes).
for codec in gzip lz4; do
  $J collect preset=paper configs=[push-block,pick-place-block] \
    "episodes={clean:24,band:0,s50:0,s20:0,s0:0}" split=[0.8,0.1,0.1] workers="$WORKERS" \
    codec=$codec out="$OUT/corpus-$codec" | tail -1
  du -sb "$OUT/corpus-$codec/shards"
done
echo "-- corpora done at $((SECONDS - t0)) s"

# 2. The readers: per-window vs segments, 0 / 2 / 16 workers, per codec.
for codec in gzip lz4; do
  $PY benchmarks/window_loading.py --corpus "$OUT/corpus-$codec" --windows 4096 --repeats 2 \
    --workers 0 2 "$WORKERS" --out "$OUT/window_loading_$codec.json"
done
echo "-- loaders done at $((SECONDS - t0)) s"

# 3. Training throughput at the paper preset (batch 256, bf16), compile off and on.
$PY benchmarks/train_throughput.py --preset paper --corpus "$OUT/corpus-lz4" \
  --workers "$WORKERS" --steps "$STEPS" --warmup 5 --compile both --out "$OUT/train_throughput.json"
echo "-- training done at $((SECONDS - t0)) s"

# 4. Planning: one CEM 300 x 30 plan with the paper model (goal < 0.5 s), and batched control.
$PY benchmarks/plan_latency.py --model paper --search paper --plans 5 --device "${DEVICE:-cuda}" \
  | tee "$OUT/plan_latency.jsonl"
$PY benchmarks/control_batch.py --model paper --search paper --batch 16 --device "${DEVICE:-cuda}" \
  --out "$OUT/control_batch.json"
echo "-- planning done at $((SECONDS - t0)) s"

# 5. Last (a time limit cuts it first): where the paper-preset step's GPU time goes.
$PY benchmarks/train_step_profile.py --preset paper --corpus "$OUT/corpus-lz4" --steps 5 \
  --out "$OUT/train_step_profile.json"
echo "== done in $((SECONDS - t0)) s; numbers in $OUT/"
