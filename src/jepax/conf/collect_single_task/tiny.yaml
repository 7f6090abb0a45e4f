# @package _global_
# The CPU default (`jepax demo suite=tworoom`): 64 px frames at LeWM's frameskip 5.
episodes: 160
episode_steps: 200
episodes_per_shard: 40
image_size: 64
workers: 2
