# @package _global_
# LeWM's image size (224 px) and frameskip (5); size the episode count to your cluster.
episodes: 10000
episode_steps: 200
episodes_per_shard: 100
image_size: 224
workers: 16
