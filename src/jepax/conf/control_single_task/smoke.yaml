# @package _global_
preset: smoke
scenarios: {n: 2}
