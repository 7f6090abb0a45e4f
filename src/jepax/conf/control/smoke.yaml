# @package _global_
scenarios: {per_family: 2}
