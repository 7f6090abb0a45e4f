#!/usr/bin/env bash
# The fair-comparison experiments of docs/results.md as one prepared script (for a GPU machine when
# one is lent; it runs on a CPU too, slowly): the Two-Room budget sweep, Two-Room arms x 3 seeds
# at the chosen budget with control, and the tabletop slice arms x 3 seeds. Every stage resumes,
# so the script can be rerun after an interruption or a time limit.
#
#   bash scripts/fair_comparison.sh                   # tiny preset, out under runs/fair
#   PRESET=smoke OUT=/tmp/fair bash scripts/fair_comparison.sh   # a minute: checks the script
#   STEPS=912 SEEDS=[0,1,2] bash scripts/fair_comparison.sh
set -euo pipefail
cd "$(dirname "$0")/.."
J=${JEPAX:-.venv/bin/jepax}
PRESET=${PRESET:-tiny}
OUT=${OUT:-runs/fair}
SEEDS=${SEEDS:-[0,1,2]}
if [ "$PRESET" = smoke ]; then
  STEPS=${STEPS:-4}; BUDGETS=${BUDGETS:-[2,4]}; TT_EPISODES="{clean:4}"
else
  STEPS=${STEPS:-912}; BUDGETS=${BUDGETS:-[228,456,912,1824]}; TT_EPISODES="{clean:40,band:10,s50:10}"
fi
TT_CONFIGS="[push-block,push-book,push-eraser,pick-place-block,pick-place-tennis-ball]"

# Two-Room: one corpus for every run.
$J collect suite=tworoom preset="$PRESET" out="$OUT/tworoom-corpus" seed=0
$J sweep data="$OUT/tworoom-corpus" preset="$PRESET" out="$OUT/tworoom" arms=[visual,jepax] \
  seeds=[0] steps="$BUDGETS" with_control=false
$J sweep data="$OUT/tworoom-corpus" preset="$PRESET" out="$OUT/tworoom" \
  arms=[visual,jepax,regress,shuffle] seeds="$SEEDS" steps="[$STEPS]"

# Tabletop slice: pushing and grasp-move-place, 60 episodes per configuration, 20 % test.
$J collect preset="$PRESET" out="$OUT/tabletop-corpus" configs="$TT_CONFIGS" \
  episodes="$TT_EPISODES" split=[0.7,0.1,0.2] seed=0
$J sweep data="$OUT/tabletop-corpus" preset="$PRESET" out="$OUT/tabletop" \
  arms=[visual,jepax,regress,shuffle] seeds="$SEEDS" steps="[$STEPS]"
echo "reports: $OUT/tworoom/report/report.md $OUT/tabletop/report/report.md"
