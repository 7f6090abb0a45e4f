# @package _global_
# The CPU default (a few minutes on 2 cores, part of the ~20-minute `jepax demo`): every
# implemented configuration, clean + two noise tiers.
preset: tiny
configs: []
episodes: {clean: 12, band: 4, s50: 4}
episodes_per_shard: 6
image_size: 64
workers: 2
calibration: {episodes: 12, max_iters: 6}
