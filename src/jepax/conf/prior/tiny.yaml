# @package _global_
# The CPU default: the paper's VAE on a tenth of its schedule (about 2 minutes on one core).
preset: tiny
prior:
  steps: 2000
