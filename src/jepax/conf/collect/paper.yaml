# @package _global_
# The paper's corpus (Appendix G): 450 clean episodes per configuration plus four noise tiers
# (5,104 / 4,752 / 4,752 / 4,752 episodes over 22 configurations: ~232 / 216 / 216 / 216 each).
configs: []
episodes: {clean: 450, band: 232, s50: 216, s20: 216, s0: 216}
episodes_per_shard: 50
image_size: 224
workers: 2
calibration: {episodes: 100, max_iters: 10}
