# @package _global_
# Seconds, for tests.
progress: false
probe:
  steps: 100
  batch: 128
  width: 128
  horizon: 5
