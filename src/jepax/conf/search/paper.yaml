# @package planner.search
# The paper's (and LeWM's) budget: 300 samples x 30 iterations, 30 elites. The defaults of
# jepax.plan.config.SearchConfig; nothing to override.
{}
