# @package _global_
preset: smoke
scenarios: {per_family: 2}
