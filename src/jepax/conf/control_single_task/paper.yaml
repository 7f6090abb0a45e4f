# @package _global_
# LeWM's protocol: 150 paired scenarios, goal offset 25, budget 50 (the schema's defaults).
scenarios: {n: 150}
