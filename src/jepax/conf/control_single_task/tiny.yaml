# @package _global_
# The CPU size: 50 paired scenarios (LeWM's N = 150 at the paper preset).
preset: tiny
scenarios: {n: 50}
