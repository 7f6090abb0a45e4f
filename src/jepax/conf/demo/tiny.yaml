# @package _global_
# The CPU default. steps: 912 = 4x the old 3-epoch budget on Two-Room, chosen from the budget
# sweep in the README (`jepax sweep ... steps=[228,456,912,1824]`): from 912 steps on, doubling
# the budget leaves Visual's drift and R² unchanged and moves JEPA-x's by 0.005 and 0.001.
# jobs: 2 arms side by side (Stages.parallel): on a 2-core CPU two tiny runs at one torch thread
# each finish sooner than one after the other at two.
preset: tiny
steps: 912
batch_size: null
jobs: 2
