#!/usr/bin/env bash
# The paper-scale numbers of a GPU machine in one prepared run (~8 min on one H100), on a machine
# that has only its own Python (CUDA PyTorch, Lightning, transformers, h5py, ...: no virtual
# environment, no network): the rest comes as wheels in .gpu_bundle/ (benchmarks/gpu_bundle.sh,
# run beforehand where a package registry is reachable), installed into a folder of the run's
# own, with jepax imported from this checkout (PYTHONPATH=src).
#
#   bash benchmarks/gpu_bundle.sh                # here, once: the wheels (~15 MiB)
#   bash benchmarks/gpu_check.sh                 # there: writes $OUT (default gpu_check/)
#   DEVICE=cpu PY=/path/to/python bash benchmarks/gpu_check.sh   # CPU dry run, smoke sizes
#   bash scripts/gpu_dry_run.sh                  # the CPU dry run on a bare Python, built here
#
# Steps, in this order (each under its own `timeout`, T_* seconds, and all of them within
# BUDGET seconds of the start, so a step that does not fit is cut or skipped and the next one
# runs; on a GPU the limits add up to ~8 min with the install):
#   env       date, commit, command, machine, interpreter, torch, GPU, versions; jepax and the
#             bundle import; a MuJoCo frame renders                             -> env.json
#   planning  one CEM and one z-CEM 300 x 30 plan with the paper model (aim < 0.5 s), and
#             batched vs sequential control of CTRL_BATCH scenarios (aim >= 4x) -> planning.json
#   collect   a 224-px tabletop corpus (2 configurations x EPISODES clean episodes), LZ4 first
#             (the training steps read it), gzip after the training steps      -> collect.json
#   train     paper-preset windows/s (batch 256, bf16 autocast, fused AdamW) of Visual and
#             JEPA-x, in memory and through the loader (WORKERS workers), with peak memory,
#             compile off (with stable-worldmodel 0.1.1's LeWM step on the same batch:
#             aim jepax/swm time <= 0.5), then compile on, one run an arm -> train_throughput.json
#   loaders   WindowDataset / segment readers' windows/s with LOAD_WORKERS workers per codec,
#             against the step's demand (the training rows' windows/s)  -> window_loading.json
#   profile   where the paper-preset step's time goes                 -> train_step_profile.json
#   summary   one row per measurement with its aim; printed last          -> summary.json
# Every step's JSON is written as it finishes ({rc, seconds, cut, result}; the benchmarks write
# their rows as they go, so a cut step keeps the rows it measured, marked complete: false), so a
# time limit keeps what was measured; $OUT holds those 7 files and gpu_check.log, nothing else
# (corpora and scratch live in $WORK, removed at the end unless WORK is given).
#
# Left out against the full install: dm_control (LeWM's Reacher env), libigl (SDF descriptors
# of user meshes), hdf5plugin's filters other than LZ4, and the LeWM envs' extras: the check
# collects the tabletop suite only (see benchmarks/gpu_bundle.sh).
#
# DEVICE=cpu: every step on the CPU (CUDA_VISIBLE_DEVICES is emptied) at the smoke sizes (32-px
# corpus of 2 x 5 episodes, smoke model and search, 2 timed steps, compile on for Visual only),
# 2.5-7 min on 2 cores: it checks that the script, the bundle and the JSON files work.
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
# What this run was asked (the variables below that were set), for env.json and the summary
cmd=""
for v in DEVICE PY OUT BUNDLE WORK SITE BUDGET CPRESET PRESET SEARCH EPISODES WORKERS \
  LOAD_WORKERS STEPS WARMUP WINDOWS REPEATS PLANS CTRL_BATCH PROFILE_STEPS COMPILE_ARMS THREADS \
  CONFIGS OTHER_TIERS SPLIT T_ENV T_PLAN T_CTRL T_COLLECT T_COLLECT2 T_TRAIN T_TRAIN_COMPILED \
  T_LOAD T_LOAD2 T_PROFILE; do
  [ -n "${!v+x}" ] && cmd+="$v=${!v@Q} "
done
export GPU_CHECK_COMMAND="${cmd}bash benchmarks/gpu_check.sh"
PY=${PY:-python3}
DEVICE=${DEVICE:-cuda}
OUT=${OUT:-gpu_check}
BUNDLE=${BUNDLE:-.gpu_bundle}
if [ -n "${WORK:-}" ]; then KEEP_WORK=1; else KEEP_WORK=0; WORK=$(mktemp -d -t gpu_check.XXXXXX); fi
SITE=${SITE:-$WORK/site}
if [ "$DEVICE" = cpu ]; then
  export CUDA_VISIBLE_DEVICES=""
  : "${CPRESET:=smoke}" "${PRESET:=smoke}" "${SEARCH:=smoke}" "${EPISODES:=5}" "${WORKERS:=2}"
  : "${LOAD_WORKERS:=0 2}" "${STEPS:=2}" "${WARMUP:=1}" "${WINDOWS:=128}" "${REPEATS:=1}"
  : "${PLANS:=1}" "${CTRL_BATCH:=2}" "${PROFILE_STEPS:=2}" "${COMPILE_ARMS:=visual}"
  : "${THREADS:=1}" "${CONFIGS:=[push-block,pick-place-block]}" "${OTHER_TIERS:=band:0}"
  # 3 of the 5 episodes a configuration for training: >= 64 windows, the readers' batch
  : "${SPLIT:=[0.6,0.2,0.2]}"
else
  : "${CPRESET:=paper}" "${PRESET:=paper}" "${SEARCH:=paper}" "${EPISODES:=24}" "${WORKERS:=16}"
  : "${LOAD_WORKERS:=$WORKERS}" "${STEPS:=20}" "${WARMUP:=5}" "${WINDOWS:=2048}" "${REPEATS:=1}"
  : "${PLANS:=5}" "${CTRL_BATCH:=16}" "${PROFILE_STEPS:=5}" "${COMPILE_ARMS:=visual jepax}"
  : "${THREADS:=0}" "${CONFIGS:=[push-block,pick-place-block]}" "${SPLIT:=[0.8,0.1,0.1]}"
  : "${OTHER_TIERS:=band:0,s50:0,s20:0,s0:0}"  # the preset's noise tiers, none collected
fi
# Each step's time limit (s; T_TRAIN_COMPILED is per arm) and the whole run's (BUDGET, from the
# start, the install included): on a GPU the limits add up to 475 s, the budget 480 s.
# DEVICE=cpu: 3x (a shared 2-core machine), 4 min for a cold compile, 25 min in all.
[ "$DEVICE" = cpu ] && x=3 || x=1
T_ENV=${T_ENV:-$((25 * x))} T_PLAN=${T_PLAN:-$((30 * x))} T_CTRL=${T_CTRL:-$((40 * x))}
T_COLLECT=${T_COLLECT:-$((60 * x))} T_COLLECT2=${T_COLLECT2:-$((25 * x))}
T_TRAIN=${T_TRAIN:-$((90 * x))} T_TRAIN_COMPILED=${T_TRAIN_COMPILED:-$((x > 1 ? 240 : 60))}
T_LOAD=${T_LOAD:-$((30 * x))} T_LOAD2=${T_LOAD2:-$((25 * x))} T_PROFILE=${T_PROFILE:-$((30 * x))}
BUDGET=${BUDGET:-$((x > 1 ? 1500 : 480))}

mkdir -p "$OUT" "$WORK"
for f in env collect window_loading train_throughput planning train_step_profile summary; do
  rm -f "$OUT/$f.json"  # record() adds to a file: none left from an earlier run
done
rm -f "$OUT/gpu_check.log"
exec > >(tee -a "$OUT/gpu_check.log") 2>&1
TEE=$!
cleanup() {
  [ "$KEEP_WORK" = 1 ] || rm -rf "$WORK"
  exec >&- 2>&-
  wait "$TEE" 2>/dev/null  # the log whole before the machine takes $OUT
}
trap cleanup EXIT
t0=$SECONDS
echo "== $(date -u +%FT%TZ) $GPU_CHECK_COMMAND"
echo "   device=$DEVICE py=$PY work=$WORK budget=${BUDGET}s" \
  "$(nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || echo no-gpu)"

# The bundle: into a folder of this run's own; jepax from the checkout.
ls "$BUNDLE"/*.whl >/dev/null 2>&1 || { echo "no wheels in $BUNDLE: run benchmarks/gpu_bundle.sh first"; exit 2; }
"$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --disable-pip-version-check \
  --target "$SITE" "$BUNDLE"/*.whl 2>&1 | grep -v -e "^WARNING: Location" -e "^Looking in"
[ "${PIPESTATUS[0]}" = 0 ] || { echo "the bundle does not install into $PY"; exit 2; }
export PYTHONPATH="$SITE:$ROOT/src${PYTHONPATH:+:$PYTHONPATH}" GPU_CHECK_BUNDLE=$BUNDLE
export PYTHONUNBUFFERED=1 MUJOCO_GL=${MUJOCO_GL:-egl} JEPAX_CACHE=${JEPAX_CACHE:-$WORK/cache}
[ "$DEVICE" = cpu ] && export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# GL loaders where the machine has none (a bare GPU image): the bundle's debs, unpacked into /.
if [ "$DEVICE" != cpu ]; then
  if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' && [ "$(id -u)" = 0 ] \
    && ls "$BUNDLE"/gl/*.deb >/dev/null 2>&1; then
    for f in "$BUNDLE"/gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
    echo "-- GL loaders unpacked from $BUNDLE/gl"
  fi
  # NVIDIA's EGL vendor file: where the container runtime mounts the driver, else one naming
  # the driver's EGL library when the loader finds it (the env step renders a frame to check)
  nv=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  if [ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" ]; then
    if [ -f "$nv" ]; then
      export __EGL_VENDOR_LIBRARY_FILENAMES=$nv
    elif ldconfig -p 2>/dev/null | grep -q 'libEGL_nvidia.so.0'; then
      echo '{"file_format_version": "1.0.0", "ICD": {"library_path": "libEGL_nvidia.so.0"}}' \
        >"$WORK/10_nvidia.json"
      export __EGL_VENDOR_LIBRARY_FILENAMES=$WORK/10_nvidia.json
    fi
  fi
fi
echo "-- bundle installed at $((SECONDS - t0)) s"

RC=0 DT=0
RESERVE=5  # seconds kept for the summary
step() {  # step NAME LIMIT CMD...: CMD under min(LIMIT, what BUDGET leaves); sets RC and DT
  local name=$1 limit=$2 s=$SECONDS left
  shift 2
  left=$((BUDGET - RESERVE - (SECONDS - t0)))
  if [ "$left" -lt 5 ]; then
    echo "-- $name skipped: the run's budget (${BUDGET} s) is spent"
    RC=124 DT=0
    return
  fi
  [ "$limit" -gt "$left" ] && limit=$left
  echo "-- $name (limit ${limit} s) at $((SECONDS - t0)) s"
  # tqdm's progress bars: one line each in the log, not a line per update
  timeout -k 5 "$limit" "$@" 2>&1 | tr '\r' '\n' | grep --line-buffered -v -E '[0-9]+%\|'
  RC=${PIPESTATUS[0]} DT=$((SECONDS - s))
  case $RC in
    0) echo "-- $name done in $DT s" ;;
    124 | 137) echo "-- $name cut by its limit after $DT s" ;;
    *) echo "-- $name failed (rc=$RC) after $DT s" ;;
  esac
}
record() { "$PY" benchmarks/gpu_check_report.py record "$OUT/$1" "$2" "$RC" "$DT" "${3:-}"; }
threads() { [ "$THREADS" -gt 0 ] && echo "--threads $THREADS"; }
have() { [ -f "$WORK/corpus-$1/manifest.json" ]; }
collect() {  # collect CODEC LIMIT
  step "collect_$1" "$2" "$PY" -m jepax collect preset="$CPRESET" configs="$CONFIGS" \
    "episodes={clean:$EPISODES,$OTHER_TIERS}" split="$SPLIT" workers="$WORKERS" \
    codec="$1" out="$WORK/corpus-$1"
  record collect.json "$1" "$WORK/corpus-$1"
}
loaders() {  # loaders CODEC LIMIT
  if have "$1"; then
    # shellcheck disable=SC2086
    step "window_loading_$1" "$2" "$PY" benchmarks/window_loading.py --corpus "$WORK/corpus-$1" \
      --windows "$WINDOWS" --repeats "$REPEATS" --workers $LOAD_WORKERS \
      --out "$WORK/window_loading_$1.json"
  else
    echo "-- window_loading_$1 skipped: no $1 corpus"
    RC=1 DT=0
  fi
  record window_loading.json "$1" "$WORK/window_loading_$1.json"
}

# 1. What runs where.
step env "$T_ENV" "$PY" benchmarks/gpu_check_report.py env "$WORK/env.json"
cp "$WORK/env.json" "$OUT/env.json" 2>/dev/null \
  || echo "{\"env\": null, \"rc\": $RC, \"seconds\": $DT}" >"$OUT/env.json"

# 2. Planning (no corpus needed): CEM / z-CEM plan latency, batched vs sequential control.
# shellcheck disable=SC2046
step plan_latency "$T_PLAN" "$PY" benchmarks/plan_latency.py --model "$PRESET" --search "$SEARCH" \
  --plans "$PLANS" --device "$DEVICE" $(threads) --out "$WORK/plan_latency.jsonl"
record planning.json plan_latency "$WORK/plan_latency.jsonl"
# shellcheck disable=SC2046
step control_batch "$T_CTRL" "$PY" benchmarks/control_batch.py --model "$PRESET" --search "$SEARCH" \
  --batch "$CTRL_BATCH" --device "$DEVICE" $(threads) --out "$WORK/control_batch.json"
record planning.json control_batch "$WORK/control_batch.json"

# 3. The LZ4 corpus; training throughput on it, compile off (with swm); its readers.
collect lz4 "$T_COLLECT"
if have lz4; then
  # shellcheck disable=SC2046
  step train_compile_off "$T_TRAIN" "$PY" benchmarks/train_throughput.py --preset "$PRESET" \
    --corpus "$WORK/corpus-lz4" --workers "$WORKERS" --steps "$STEPS" --warmup "$WARMUP" \
    --compile off --device "$DEVICE" $(threads) --out "$WORK/train_off.json"
else
  echo "-- train_compile_off skipped: no lz4 corpus"
  RC=1 DT=0
fi
record train_throughput.json compile_off "$WORK/train_off.json"
loaders lz4 "$T_LOAD"

# 4. Compile on, one run an arm (a cut keeps the arm before it).
for arm in $COMPILE_ARMS; do
  if have lz4; then
    # shellcheck disable=SC2046
    step "train_compile_on_$arm" "$T_TRAIN_COMPILED" "$PY" benchmarks/train_throughput.py \
      --preset "$PRESET" --corpus "$WORK/corpus-lz4" --arms "$arm" --workers "$WORKERS" \
      --steps "$STEPS" --warmup "$WARMUP" --compile on --no-swm --device "$DEVICE" $(threads) \
      --out "$WORK/train_on_$arm.json"
  else
    RC=1 DT=0
  fi
  record train_throughput.json "compile_on/$arm" "$WORK/train_on_$arm.json"
done

# 5. The gzip corpus and its readers.
collect gzip "$T_COLLECT2"
loaders gzip "$T_LOAD2"

# 6. Last (the budget cuts it first): where the paper-preset step's time goes.
if have lz4; then
  # shellcheck disable=SC2046
  step train_step_profile "$T_PROFILE" "$PY" benchmarks/train_step_profile.py --preset "$PRESET" \
    --corpus "$WORK/corpus-lz4" --steps "$PROFILE_STEPS" $(threads) \
    --out "$WORK/train_step_profile.json"
else
  RC=1 DT=0
fi
record train_step_profile.json profile "$WORK/train_step_profile.json"

echo "== done in $((SECONDS - t0)) s; numbers in $OUT/"
"$PY" benchmarks/gpu_check_report.py summary "$OUT"
