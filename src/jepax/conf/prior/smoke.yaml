# @package _global_
# Seconds, for tests.
prior:
  steps: 50
  batch_size: 64
  log_every: 10
