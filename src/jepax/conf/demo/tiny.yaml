# @package _global_
# The CPU default: batch 32 for 2736 steps, the smallest budget measured at which both arms'
# runs meet the convergence rule (docs/results.md, "The default demo"): from the model of half the
# budget (an annealed snapshot, DemoConfig's snapshots [0.4] + cooldown 0.1) to the final one,
# drift JEPA-x -3.8 % and Visual +4.3 %, R² +0.001 and +0.007. At 1824 steps JEPA-x's holds
# (-3.6 %) but Visual's drift still rises by 14 %. 21 min 47 s on 2 cores.
# jobs: 2 arms side by side (Stages.parallel): on a 2-core CPU two tiny runs at one torch
# thread each finish sooner than one after the other at two.
steps: 2736
batch_size: 32
jobs: 2
