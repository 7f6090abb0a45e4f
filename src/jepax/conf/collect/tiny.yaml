# @package _global_
# The CPU default (a few minutes on 2 cores, part of the ~20-minute `jepax demo`): every
# configuration (all 22), clean + two noise tiers.
configs: []
episodes: {clean: 8, band: 3, s50: 3}
episodes_per_shard: 7
image_size: 64
workers: 2
calibration: {episodes: 12, max_iters: 6}
