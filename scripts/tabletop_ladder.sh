#!/usr/bin/env bash
# The tabletop control ladder at CPU scale (docs/results/tabletop-ladder.md): a five-configuration
# slice rendered by the workspace camera, Visual and JEPA-x x 3 seeds, and every rung of the
# ladder (Expert, simulator + state / pixels / latent, world model + latent, Random) under both
# scenario protocols (subtask segments, LeWM's goal offset); both success readings are recorded
# in every control.json. Every step resumes: a finished step (its control.json) is skipped, so
# the script can be rerun after an interruption.
#
#   bash scripts/tabletop_ladder.sh                          # out under runs/ladder, ~3 h on 2 cores
#   PRESET=smoke OUT=/tmp/ladder bash scripts/tabletop_ladder.sh   # a few minutes: checks the script
#   IMAGE_SIZE=112 PATCH_SIZE=14 OUT=runs/ladder112 bash scripts/tabletop_ladder.sh
#       # frames at which every asset covers >= 8 x 8 px; patch 14 keeps the 64-px runs' 8 x 8 tokens
#
# What is cut at CPU scale (state it beside any number): the subtask protocol takes the first
# SUB_PER_FAMILY segments per family (the goal-offset one GO_PER_FAMILY starts); the simulator
# rungs search half the iterations of the model rows (SIM_ITERS) over the first SIM_PER_FAMILY
# (sim + latent: SIM_LATENT_PER_FAMILY; subtask: SUB_SIM) scenarios per family of the same draw,
# stopping a scenario at its first success (so their `end` reading is not measured); sim +
# latent uses the seed-0 encoder of each arm.
set -euo pipefail
cd "$(dirname "$0")/.."
J=${JEPAX:-.venv/bin/jepax}
PRESET=${PRESET:-tiny}
OUT=${OUT:-runs/ladder}
SEEDS=${SEEDS:-[0,1,2]}
CAMERA=${CAMERA:-workspace}
IMAGE_SIZE=${IMAGE_SIZE:-}  # frame side; empty: the preset's (64 px at tiny)
PATCH_SIZE=${PATCH_SIZE:-}  # ViT patch side; empty: the preset's (8 px at tiny)
CONFIGS="[push-block,push-book,push-eraser,pick-place-block,pick-place-tennis-ball]"
if [ "$PRESET" = smoke ]; then
  EPISODES="{clean:4}"; STEPS=4; GO_PER_FAMILY=2; SUB_PER_FAMILY=2; SIM_PER_FAMILY=1
  SIM_LATENT_PER_FAMILY=1; SIM_ITERS=1; SUB_SIM=1; WORKERS=1
else
  EPISODES="{clean:40,band:10,s50:10}"; STEPS=912; GO_PER_FAMILY=50; SUB_PER_FAMILY=12
  SIM_PER_FAMILY=8; SIM_LATENT_PER_FAMILY=4; SIM_ITERS=5; SUB_SIM=8; WORKERS=2
fi
C="$OUT/corpus"; S="$OUT/sweep"; L="$OUT/ladder"
FRAME=(); MODEL=""  # the frame size is the corpus's and the model's, the patch the model's
if [ -n "$IMAGE_SIZE" ]; then FRAME=(image_size="$IMAGE_SIZE"); MODEL=",'model.vision.image_size=$IMAGE_SIZE'"; fi
if [ -n "$PATCH_SIZE" ]; then MODEL="$MODEL,'model.vision.patch_size=$PATCH_SIZE'"; fi

$J collect preset="$PRESET" out="$C" camera="$CAMERA" "${FRAME[@]}" configs="$CONFIGS" \
  episodes="$EPISODES" split=[0.7,0.1,0.2] seed=0
$J sweep data="$C" preset="$PRESET" out="$S" arms=[visual,jepax] seeds="$SEEDS" steps="[$STEPS]" \
  "train_overrides=['train.batch_size=64'$MODEL]" with_control=false jobs=2
[ -f "$OUT/prior/action_prior/weights.pt" ] || $J train-action-prior data="$C" preset="$PRESET" out="$OUT/prior"
PRIOR="$OUT/prior/action_prior"

control() {  # control <out dir> <overrides...>: skipped when <out dir>/control.json exists
  local dir=$1; shift
  [ -f "$dir/control.json" ] || $J control data="$C" preset="$PRESET" out="$dir" "$@"
}
for proto in goal_offset subtask; do
  if [ "$proto" = goal_offset ]; then N=$GO_PER_FAMILY; SIMN=$SIM_PER_FAMILY; else N=$SUB_PER_FAMILY; SIMN=$SUB_SIM; fi
  P=(scenarios.protocol="$proto" scenarios.per_family="$N")
  SIM=(planner=zcem planner.prior="$PRIOR" planner.dynamics=sim planner.search.iterations="$SIM_ITERS"
       scenarios.protocol="$proto" scenarios.per_family="$SIMN" stop_at_success=true workers="$WORKERS")
  control "$L/$proto/expert" planner=expert "${P[@]}"
  control "$L/$proto/random" planner=random "${P[@]}"
  control "$L/$proto/sim-state" "${SIM[@]}" planner.cost=state
  if [ "$proto" = goal_offset ]; then
    control "$L/$proto/sim-pixels" "${SIM[@]}" planner.cost=pixels
    for arm in visual jepax; do
      control "$L/$proto/sim-latent-$arm" "${SIM[@]}" planner.cost=latent \
        scenarios.per_family="$SIM_LATENT_PER_FAMILY" run="$S/runs/${arm}_seed0_steps$STEPS"
    done
  fi
  for run in "$S"/runs/*_steps"$STEPS"; do  # the model rows: each run's own control result
    control "$run/eval/control-$proto" planner=zcem planner.prior="$PRIOR" run="$run" batch=8 \
      "${P[@]}"
  done
done
# One report per protocol: Table 4-5 layouts, paired tests (JEPA-x - Visual per seed and
# pooled), and the ladder (refs: Expert and Random on the full draw; ladder: the sim rungs).
for proto in goal_offset subtask; do
  runs=$(ls -d "$S"/runs/*_steps"$STEPS" | paste -sd, -)
  sims=$(ls -d "$L/$proto"/sim-* | paste -sd, -)
  $J report runs="[$runs]" refs="[$L/$proto/random,$L/$proto/expert]" ladder="[$sims]" \
    control_result="control-$proto" out="$OUT/report-$proto"
done
echo "reports: $OUT/report-goal_offset/report.md $OUT/report-subtask/report.md"
