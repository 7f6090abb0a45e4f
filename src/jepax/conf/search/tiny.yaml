# @package planner.search
# The CPU default: a ninth of the paper's rollouts (100 samples x 10 iterations, top 10%), so a
# plan with the tiny model takes a fraction of a second on one core.
samples: 100
iterations: 10
elites: 10
