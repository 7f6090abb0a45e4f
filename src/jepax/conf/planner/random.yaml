# The chance reference row: uniform random chunks in [-1, 1] (planner.search is not read).
defaults:
  - schema
  - _self_
name: random
