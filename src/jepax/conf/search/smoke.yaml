# @package planner.search
# Seconds, for tests: 16 samples x 2 iterations.
samples: 16
iterations: 2
elites: 4
