# @package _global_
# Seconds: a tiny real corpus for tests: one configuration of each of three evaluated groups, and
# topple-can of the righting/toppling group (training data only: control never samples it).
configs: [push-block, pick-place-block, stack-block-on-book, topple-can]
episodes: {clean: 3, band: 1}
episodes_per_shard: 4
image_size: 32
workers: 1
calibration: {episodes: 3, max_iters: 2}
