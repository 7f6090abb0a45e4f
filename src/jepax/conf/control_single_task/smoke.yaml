# @package _global_
scenarios: {n: 2}
