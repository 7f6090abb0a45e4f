# @package _global_
# The CPU default (a few minutes per probe on 2 cores); horizon 10 because tiny corpora have
# episodes of ~15-40 rows (a start needs history + horizon rows of its episode).
probe:
  steps: 1500
  batch: 256
  horizon: 10
