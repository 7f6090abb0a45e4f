# @package _global_
# Seconds, for tests: the train preset's own (epoch) budget, one arm at a time.
steps: null
batch_size: null
jobs: 1
