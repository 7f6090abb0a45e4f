# @package _global_
# The CPU default. Batch 32 for 1824 steps: the compute of 912 steps of batch 64, twice the
# optimizer steps. Chosen from two budget sweeps on the Two-Room tiny corpus (README, "Fair
# comparisons"): at batch 64 the drift and R² of both arms still move between 456 and 912
# steps; at batch 32 JEPA-x's hold from 912 to 1824 steps (drift -4.1 %, R² +0.001) and
# Visual's drift does (+3.3 %) while its R² still gains 0.011 (0.983 -> 0.994).
# snapshots [0.4] + cooldown 0.1 (DemoConfig's defaults): the model of half the budget, so
# each run's probe test is that doubling test inside the run, for 10 % more training.
# jobs: 2 arms side by side (Stages.parallel): on a 2-core CPU two tiny runs at one torch
# thread each finish sooner than one after the other at two.
preset: tiny
steps: 1824
batch_size: 32
jobs: 2
