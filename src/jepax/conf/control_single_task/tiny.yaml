# @package _global_
# The CPU size: 50 paired scenarios (LeWM's N = 150 at the paper preset).
scenarios: {n: 50}
