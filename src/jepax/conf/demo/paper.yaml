# @package _global_
# The paper's sizes: the train preset's own budget, one arm at a time (one GPU).
steps: null
batch_size: null
jobs: 1
