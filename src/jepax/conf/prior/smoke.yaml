# @package _global_
# Seconds, for tests.
preset: smoke
prior:
  steps: 50
  batch_size: 64
  log_every: 10
