# @package _global_
# The CPU default (minutes on 2 cores): every implemented configuration, clean + two noise tiers.
preset: tiny
configs: []
episodes: {clean: 16, band: 6, s50: 6}
episodes_per_shard: 8
image_size: 64
workers: 2
calibration: {episodes: 16, max_iters: 7}
