# @package _global_
# The CPU default: the paper's VAE on a twentieth of its schedule (about a minute on one core).
prior:
  steps: 1000
