# @package _global_
# Seconds: a handful of short episodes, for tests.
episodes: 6
episode_steps: 40
episodes_per_shard: 3
image_size: 32
workers: 1
