#!/usr/bin/env bash
# The paper's Tables 1-2 on LeWM's four single-task environments, as one resumable script: for
# each environment a corpus, a budget sweep of Visual and JEPA-x (seed 0, with control, so the
# convergence rule's control test judges each budget too: on Reacher control kept moving after
# loss and probes had settled) that doubles the budget from FIRST_STEPS until both pass the
# convergence rule (or MAX_STEPS is reached; on Reacher that took 21888 steps), then Visual,
# JEPA-x, Regress and Shuffle x 3 training seeds at that budget with LeWM's control protocol,
# the Random and Expert reference rows of the sweep, and, where many starts already meet their
# goal (Cube), the unsolved-only draw beside it. Two-Room gets a second corpus (data seed 1).
# `<out>/report` has Tables 1-2 over the environments of ENVS (data seed 0),
# `<out>/<env>/arms/report*` one environment each. Every stage resumes: rerun the script after
# an interruption.
#
#   bash scripts/tables12.sh                                  # tiny preset, out under runs/tables12
#   PRESET=smoke OUT=/tmp/t12 ENVS="tworoom" bash scripts/tables12.sh   # a minute: checks the script
#   ENVS="pusht reacher" BUDGETS=[1368,2736,5472] bash scripts/tables12.sh   # a fixed ladder
#   MAX_STEPS=5472 bash scripts/tables12.sh                   # stop doubling at 5472 steps
#   STEPS_CUBE=5472 bash scripts/tables12.sh                  # skip the budget choice for Cube
set -euo pipefail
cd "$(dirname "$0")/.."
J=${JEPAX:-.venv/bin/jepax}
PY=${PYTHON:-.venv/bin/python}
PRESET=${PRESET:-tiny}
OUT=${OUT:-runs/tables12}
ENVS=${ENVS:-"tworoom pusht cube reacher"}
SEEDS=${SEEDS:-[0,1,2]}
ARMS=${ARMS:-[visual,jepax,regress,shuffle]}
JOBS=${JOBS:-1}
# The budget ladder: BUDGETS (a list, every budget trained) when given, else FIRST_STEPS doubled
# until every run of a budget passes the convergence rule or MAX_STEPS is reached.
if [ "$PRESET" = smoke ]; then
  FIRST_STEPS=${FIRST_STEPS:-2}; MAX_STEPS=${MAX_STEPS:-4}; BATCH=${BATCH:-4}
else
  FIRST_STEPS=${FIRST_STEPS:-1368}; MAX_STEPS=${MAX_STEPS:-21888}; BATCH=${BATCH:-32}
fi
TRAIN="train_overrides=['train.batch_size=$BATCH']"

# The smallest budget of a budget sweep at which every run passes the convergence rule, from the
# sweep's report.json; prints nothing when no budget does.
choose_budget() {
  "$PY" - "$1" <<'EOF'
import json, sys
runs = json.load(open(sys.argv[1]))["training"]
budgets = sorted({r["steps"] for r in runs})
ok = [b for b in budgets if all(r["converged"] for r in runs if r["steps"] == b)]
print(ok[0] if ok else "")
EOF
}

# sweep_budgets <corpus> <dir>: the budget sweep of Visual and JEPA-x (seed 0), its ladder
# growing one doubling at a time (each sweep reuses the budgets already trained); prints the
# chosen budget (the largest, with a warning, when none converges).
sweep_budgets() {
  local ladder=${BUDGETS:-[$FIRST_STEPS]} steps last
  while :; do
    $J sweep data="$1" preset="$PRESET" out="$2" arms=[visual,jepax] seeds=[0] \
      steps="$ladder" "$TRAIN" jobs="$JOBS" >&2
    steps=$(choose_budget "$2/report/report.json")
    [ -n "$steps" ] && break
    last=${ladder##*,}; last=${last#[}; last=${last%]}
    if [ -n "${BUDGETS:-}" ] || [ $((2 * last)) -gt "$MAX_STEPS" ]; then
      echo "no budget of $ladder converges every run; using $last" >&2
      steps=$last
      break
    fi
    ladder="${ladder%]},$((2 * last))]"
  done
  echo "$steps"
}

runs=() refs=()  # the runs and references of the report over every environment
for env in $ENVS; do
  corpora="$env"
  [ "$env" = tworoom ] && corpora="tworoom tworoom-d1"
  for name in $corpora; do
    seed=0
    [ "$name" = tworoom-d1 ] && seed=1
    data="$OUT/$name/corpus"
    [ -f "$data/manifest.json" ] || $J collect suite="$env" preset="$PRESET" seed="$seed" out="$data"
    var="STEPS_$(echo "$env" | tr '[:lower:]' '[:upper:]')"
    steps=${!var:-}
    [ -n "$steps" ] || steps=$(sweep_budgets "$data" "$OUT/$name/budget")
    echo "budget $name: $steps optimizer steps of batch $BATCH"
    # Cube: most 25-step goals are met at the start on its slow data; the unsolved-only draw
    # (runs' eval/control-unsolved, refs-unsolved, report-unsolved) goes beside the first.
    unsolved=false
    [ "$env" = cube ] && unsolved=true
    $J sweep data="$data" preset="$PRESET" out="$OUT/$name/arms" arms="$ARMS" seeds="$SEEDS" \
      steps="[$steps]" "$TRAIN" jobs="$JOBS" unsolved_too="$unsolved"
    [ "$name" = "$env" ] || continue
    for arm in $(echo "$ARMS" | tr -d '[]' | tr , ' '); do
      for s in $(echo "$SEEDS" | tr -d '[]' | tr , ' '); do
        runs+=("$OUT/$name/arms/runs/${arm}_seed${s}_steps$steps")
      done
    done
    refs+=("$OUT/$name/arms/refs/random" "$OUT/$name/arms/refs/expert")
  done
done
# Tables 1-2 over the environments of ENVS (data seed 0: a report compares one corpus each).
$J report "runs=[$(IFS=,; echo "${runs[*]}")]" "refs=[$(IFS=,; echo "${refs[*]}")]" out="$OUT/report"
echo "reports: $OUT/report/report.md $(ls "$OUT"/*/arms/report*/report.md | tr '\n' ' ')"
