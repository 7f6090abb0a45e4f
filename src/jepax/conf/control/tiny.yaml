# @package _global_
preset: tiny
scenarios: {per_family: 6}
